"""TCU end-of-line functions (sans-I/O).

Per cycle the TCU takes the automation's decoded command (or ``None`` if no valid command
frame arrived) and the plant's sensor values, and returns the valve commands for the
actuators plus the values for its status frames:

* **pressure commands -> valve commands** through the TCU's own calibration table (bar ->
  mA, the inverse of the valve characteristic), with IO-control overrides from UDS 0x2F;
* **command timeout**: no valid command for ``command_timeout_s`` -> every pressure command
  drops to zero (safe state) and DTC ``COMMAND_TIMEOUT`` is set;
* **engaged-gear estimate**: the gear whose three elements are commanded above the apply
  plateau and whose design ratio matches ``w_in / w_out`` within ``ratio_tolerance``;
* **DTCs**: ratio implausible (a full gear commanded, output turning, ratio off by more than
  the tolerance for ``fault_time_s``), pressure out of range (|p - p_cmd| above
  ``pressure_tolerance_bar`` for ``fault_time_s`` on a commanded element);
* **park-by-wire**: the automation's park request (P / not P), or a running park routine's
  (:attr:`Tcu.park_override`), becomes the park lock's command (:meth:`Tcu.park_request`);
  the status frames report the pawl's state, engagement and ratchet count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchValueError
from bench_server.ecu.dtc import Dtc, DtcTable
from bench_server.plant.ports import PARK_STATE_NAMES

if TYPE_CHECKING:
    from bench_server.plant.ports import PlantOutputs

GEAR_UNKNOWN = "?"


@dataclass(frozen=True, slots=True)
class TcuParams:
    """Calibration and identification of the TCU.

    :param elements: shift element names, in the plant's order.
    :param gears: gear name -> engaged elements.
    :param ratios: gear name -> design ratio.
    :param calib_pressure_bar: calibration breakpoints (bar), increasing.
    :param calib_current_ma: valve current at each breakpoint (mA).
    :param engage_pressure_bar: command above which an element counts as applied.
    """

    elements: tuple[str, ...]
    gears: dict[str, tuple[str, ...]]
    ratios: dict[str, float]
    calib_pressure_bar: tuple[float, ...] = (0.0, 16.0)
    calib_current_ma: tuple[float, ...] = (0.0, 1000.0)
    engage_pressure_bar: float = 2.0
    max_pressure_command_bar: float = 16.0
    command_timeout_s: float = 0.03
    ratio_tolerance: float = 0.01
    pressure_tolerance_bar: float = 1.5
    fault_time_s: float = 0.5
    vin: str = "WDD2050001A000001"
    serial: str = "TCU725-000001"
    sw_version: str = "bench-server 0.1.0"


@dataclass(frozen=True, slots=True)
class TcuCommand:
    """One decoded command from the automation."""

    pressure_bar: tuple[float, ...]
    pump_enable: bool = True
    eol_mode: int = 1
    park_request: bool = False


@dataclass
class Tcu:
    """The TCU state machine."""

    p: TcuParams
    dtcs: DtcTable = field(default_factory=DtcTable.fresh)
    overrides: dict[str, float] = field(default_factory=dict)  # UDS 0x2F, bar
    command: TcuCommand | None = None
    last_valid_s: float | None = None
    timed_out: bool = False
    gear: str = GEAR_UNKNOWN
    last_plant: PlantOutputs | None = None
    vin: str = ""
    serial: str = ""
    _ratio_bad_since: float | None = None
    _pressure_bad_since: dict[str, float] = field(default_factory=dict)
    # the last pressure command and what follows from it alone (commands change rarely)
    _cmd_key: tuple[float, ...] | None = None
    _valves: tuple[float, ...] = ()
    _commanded_gear: str | None = None
    _engaged: tuple[tuple[int, str, float], ...] = ()
    _stale_timers: bool = False
    park_override: bool | None = None  # set by the park routine (UDS 0x31 0x0203)

    def __post_init__(self) -> None:
        """Take the identification from the parameters (UDS 0x2E may rewrite it)."""
        self.vin = self.vin or self.p.vin
        self.serial = self.serial or self.p.serial

    def current_ma(self, pressure_bar: float) -> float:
        """Valve current for a pressure command (calibration table, clamped)."""
        xs, ys = self.p.calib_pressure_bar, self.p.calib_current_ma
        if pressure_bar <= xs[0]:
            return ys[0]
        for i in range(1, len(xs)):
            if pressure_bar <= xs[i]:
                f = (pressure_bar - xs[i - 1]) / (xs[i] - xs[i - 1])
                return ys[i - 1] + f * (ys[i] - ys[i - 1])
        return ys[-1]

    def commanded_bar(self) -> tuple[float, ...]:
        """Effective pressure command per element (overrides win; zero when timed out)."""
        base = (
            self.command.pressure_bar
            if self.command is not None and not self.timed_out
            else (0.0,) * len(self.p.elements)
        )
        if not self.overrides and len(base) == len(self.p.elements):
            return base
        return tuple(self.overrides.get(n, v) for n, v in zip(self.p.elements, base, strict=True))

    def step(
        self, t_s: float, command: TcuCommand | None, plant: PlantOutputs | None
    ) -> tuple[tuple[float, ...], bool]:
        """Advance one cycle; return (valve commands in mA, pump on)."""
        if command is not None:
            self.command = command
            self.last_valid_s = t_s
        if self.last_valid_s is None:
            self.timed_out = False  # nothing received yet: no automation, no fault
        else:
            self.timed_out = t_s - self.last_valid_s > self.p.command_timeout_s
            self.dtcs.report(Dtc.COMMAND_TIMEOUT, self.timed_out)
        cmd = self.commanded_bar()
        if cmd != self._cmd_key:
            p = self.p
            if len(cmd) != len(p.elements):
                raise BenchValueError(
                    f"{len(cmd)} pressure commands for {len(p.elements)} elements"
                )
            self._cmd_key = cmd
            self._valves = tuple(self.current_ma(v) for v in cmd)
            applied = {
                n for n, v in zip(p.elements, cmd, strict=True) if v >= p.engage_pressure_bar
            }
            self._commanded_gear = next(
                (g for g, els in p.gears.items() if set(els) == applied), None
            )
            self._engaged = tuple(
                (k, n, v)
                for k, (n, v) in enumerate(zip(p.elements, cmd, strict=True))
                if n in applied
            )
            self._stale_timers = True  # elements no longer commanded: cleared at diagnosis
        if plant is not None:
            self.last_plant = plant
            self._diagnose(t_s, cmd, plant)
        pump = self.command.pump_enable if self.command is not None and not self.timed_out else True
        return self._valves, pump

    def status(self, intermediate_shaft: int, session: int) -> dict[str, float]:
        """Values of the status frames (names of the ``[can.matrix] tx`` mapping)."""
        out = self.last_plant
        rpm = 60.0 / (2.0 * 3.141592653589793)
        gear = self.gear
        vals: dict[str, float] = {
            "w_in_rpm": out.w_in_rad_s * rpm if out else 0.0,
            "w_out_rpm": out.w_out_rad_s * rpm if out else 0.0,
            "w_int_rpm": out.shaft_speeds_rad_s[intermediate_shaft] * rpm if out else 0.0,
            "gear": 10.0 if gear == "R" else (15.0 if gear == GEAR_UNKNOWN else float(gear)),
            "pump": float(self.command.pump_enable if self.command else True),
            "command_timeout": float(self.timed_out),
            "eol_mode": float(self.command.eol_mode if self.command else 0),
            "session": float(session),
            "dtc_count": float(len(self.dtcs.matching(0x08))),
            "park_state": float(PARK_STATE_NAMES.index(out.park_state)) if out else 0.0,
            "park_engaged": float(out.park_engaged) if out else 0.0,
            "park_ratchets": float(min(out.park_ratchet_count, 255)) if out else 0.0,
        }
        states = out.actuator_states if out else ("S1",) * len(self.p.elements)
        for k, name in enumerate(self.p.elements):
            vals[f"pressure_bar.{name}"] = out.pressures_bar[k] if out else 0.0
            vals[f"state.{name}"] = float(int(states[k][1]))
        return vals

    def park_request(self) -> bool:
        """Return the park lock's command: P (True) or not P, the routine's first."""
        if self.park_override is not None:
            return self.park_override
        return self.command.park_request if self.command is not None else False

    def manual(self, command: TcuCommand) -> None:
        """Set the command from the control socket (manual mode: no timeout until CAN)."""
        self.command = command
        self.last_valid_s = None
        self.timed_out = False

    def _diagnose(self, t_s: float, cmd: tuple[float, ...], out: PlantOutputs) -> None:
        p = self.p
        gear = self._commanded_gear  # the gear whose elements are exactly the applied ones
        ratio = out.w_in_rad_s / out.w_out_rad_s if abs(out.w_out_rad_s) > 1.0 else None
        self.gear = GEAR_UNKNOWN
        if gear is not None and ratio is not None:
            ok = abs(ratio - p.ratios[gear]) <= p.ratio_tolerance * abs(p.ratios[gear])
            if ok:
                self.gear = gear
                self._ratio_bad_since = None
            elif self._ratio_bad_since is None:
                self._ratio_bad_since = t_s
            bad = (
                self._ratio_bad_since is not None and t_s - self._ratio_bad_since >= p.fault_time_s
            )
            self.dtcs.report(Dtc.RATIO_IMPLAUSIBLE, bad)
        any_bad = False
        meas = out.pressures_bar
        tol, bad_since = p.pressure_tolerance_bar, self._pressure_bad_since
        if self._stale_timers:  # only commanded elements can be out of range
            self._stale_timers = False
            engaged = {n for _, n, _ in self._engaged}
            for n in [n for n in bad_since if n not in engaged]:
                del bad_since[n]
        for k, name, c in self._engaged:  # the elements commanded at or above engage
            if abs(meas[k] - c) > tol:
                since = bad_since.setdefault(name, t_s)
                any_bad |= t_s - since >= p.fault_time_s
            else:
                bad_since.pop(name, None)
        self.dtcs.report(Dtc.PRESSURE_OUT_OF_RANGE, any_bad)
