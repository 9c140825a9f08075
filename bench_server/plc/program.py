"""Bench PLC scan cycle: operating modes, set-point ramps, interlocks, heartbeat watchdog.

Modes and transitions (evaluated once per scan, top row first; ``any`` = every mode):

============  ===========  ==============================================================
from          to           condition
============  ===========  ==============================================================
any           ESTOP        ``estop`` input active (latches)
ESTOP         STANDBY      ``estop`` released and a rising edge of ``reset``
FAULT         STANDBY      no fault cause any more and a rising edge of ``reset``
OFF           STANDBY      ``power_on``
STANDBY       OFF          not ``power_on``
STANDBY       READY        ``pump_on`` and ``guard_closed`` and the heartbeat alive
READY         STANDBY      not ``pump_on`` or not ``guard_closed``
READY         RUNNING      ``drives_enable`` and armed: after a fault or an e-stop the
                           enable must be seen off once (no restart by the reset alone)
RUNNING       READY        not ``drives_enable`` and the output speed ramped to zero
RUNNING       FAULT        an interlock trips (overspeed in/out, overtorque in/out for
                           longer than ``torque_debounce_s``, oil temperature, guard
                           opened) or the heartbeat is lost
READY         FAULT        the heartbeat is lost
============  ===========  ==============================================================

Outputs per mode: RUNNING follows the ramped set points.  Leaving RUNNING by a disable,
and in FAULT and ESTOP (safe stop), the input torque drops to zero at once and the output
speed ramps to zero at ``stop_ramp_rad_s2``; the drives stay enabled until the output
speed is below ``zero_speed_rad_s``, then they are switched off.  The fault code latches
until reset.  The oil pump follows ``pump_on`` except in ESTOP.

The heartbeat tag must change within ``heartbeat_timeout_s`` while the PLC is READY or
RUNNING; otherwise the PLC faults with ``HEARTBEAT``.  With ``heartbeat_on_first_change``
the watchdog arms at the first change of the tag (an automation announcing itself) and
stays armed: a bench nobody drives over the fieldbus keeps running, one whose automation
stops beating stops safely.

The oil temperature is the plant's (its sump model, :mod:`bench_server.plant.models.oil`);
the PLC passes the automation's conditioning set point ``oil_set_point_c`` on to the bench's
oil conditioning and trips above ``max_oil_temperature_c``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench_server.plant.ports import PlantOutputs


class Mode(IntEnum):
    """Operating mode (value = status-word mode field)."""

    OFF = 0
    STANDBY = 1
    READY = 2
    RUNNING = 3
    FAULT = 4
    ESTOP = 5


class Fault(IntEnum):
    """Latched fault code."""

    NONE = 0
    ESTOP = 1
    OVERSPEED_IN = 2
    OVERSPEED_OUT = 3
    OVERTORQUE_IN = 4
    OVERTORQUE_OUT = 5
    OIL_TEMPERATURE = 6
    GUARD_OPEN = 7
    HEARTBEAT = 8


# status word bits
ST_READY, ST_RUNNING, ST_FAULT, ST_ESTOP = 0x01, 0x02, 0x04, 0x08
ST_GUARD, ST_PUMP, ST_HEARTBEAT, ST_AT_SPEED = 0x10, 0x20, 0x40, 0x80


@dataclass(frozen=True, slots=True)
class PlcParams:
    """Limits and ramps of the bench."""

    speed_ramp_rad_s2: float = 200.0
    torque_ramp_nm_s: float = 1000.0
    stop_ramp_rad_s2: float = 400.0
    zero_speed_rad_s: float = 1.0
    max_input_speed_rad_s: float = 720.0
    max_output_speed_rad_s: float = 600.0
    max_input_torque_nm: float = 400.0
    max_output_torque_nm: float = 3000.0
    torque_debounce_s: float = 0.05
    max_oil_temperature_c: float = 120.0
    heartbeat_timeout_s: float = 1.0
    heartbeat_on_first_change: bool = False
    at_speed_tolerance_rad_s: float = 2.0


@dataclass
class PlcInputs:
    """Commands from the automation (the writable tags)."""

    power_on: bool = True
    pump_on: bool = True
    guard_closed: bool = True
    drives_enable: bool = False
    estop: bool = False
    reset: bool = False
    heartbeat: int = 0
    input_torque_set_nm: float = 0.0
    output_speed_set_rad_s: float = 0.0
    oil_set_point_c: float = 80.0


@dataclass(frozen=True, slots=True)
class PlcOutputs:
    """What the PLC drives on the bench after a scan."""

    drives_enabled: bool
    pump_on: bool
    input_torque_set_nm: float
    output_speed_set_rad_s: float


@dataclass
class Plc:
    """The PLC program; ``scan`` once per cycle."""

    p: PlcParams = field(default_factory=PlcParams)
    mode: Mode = Mode.OFF
    fault: Fault = Fault.NONE
    speed_sp: float = 0.0
    torque_sp: float = 0.0
    oil_c: float = 80.0
    _last_beat: int | None = None
    _beat_t: float = 0.0
    _prev_reset: bool = False
    _t: float | None = None
    _armed: bool = True
    _watching: bool | None = None
    _over_since: float | None = None
    drives_on: bool = False

    def start(self, t_s: float, cmd: PlcInputs) -> PlcOutputs:
        """Bring the PLC into the start state ``cmd`` asks for, set points without ramps.

        Scans at ``t_s`` until the mode settles (OFF -> STANDBY -> READY -> RUNNING at most);
        if it ends RUNNING the set points are taken over at once: the plant was reset into
        that operating point.
        """
        for _ in range(4):
            before = self.mode
            self.scan(t_s, cmd, None)
            if self.mode == before:
                break
        if self.mode == Mode.RUNNING:
            self.speed_sp = cmd.output_speed_set_rad_s
            self.torque_sp = cmd.input_torque_set_nm
            self.drives_on = True
        return PlcOutputs(
            self.drives_on, cmd.pump_on and self.mode != Mode.ESTOP, self.torque_sp, self.speed_sp
        )

    @property
    def watching(self) -> bool:
        """Whether the heartbeat watchdog is armed."""
        return bool(self._watching) or not self.p.heartbeat_on_first_change

    @property
    def heartbeat_age_s(self) -> float | None:
        """Time since the heartbeat last changed, at the last scan (None: no scan yet)."""
        return None if self._t is None else self._t - self._beat_t

    def values(self, cmd: PlcInputs, out: PlantOutputs | None) -> dict[str, float]:
        """Return the PLC's actual values by tag name (the read-only side of the image)."""
        m = self.mode
        return {
            "status_word": float(self.status_word(cmd, out)),
            "w_in_rad_s": out.w_in_rad_s if out else 0.0,
            "w_out_rad_s": out.w_out_rad_s if out else 0.0,
            "t_in_nm": out.t_in_nm if out else 0.0,
            "t_out_nm": out.t_out_nm if out else 0.0,
            "oil_temperature_c": self.oil_c,
            "fault_code": float(self.fault),
            "mode": float(m),
            "ready": float(m in (Mode.READY, Mode.RUNNING)),
            "running": float(m == Mode.RUNNING),
            "drives_on": float(self.drives_on),
            "speed_sp_rad_s": self.speed_sp,
            "torque_sp_nm": self.torque_sp,
        }

    def _interlock(self, t_s: float, out: PlantOutputs | None) -> Fault:
        p = self.p
        if out is None:
            return Fault.NONE
        if abs(out.w_in_rad_s) > p.max_input_speed_rad_s:
            return Fault.OVERSPEED_IN
        if abs(out.w_out_rad_s) > p.max_output_speed_rad_s:
            return Fault.OVERSPEED_OUT
        over = Fault.NONE
        if abs(out.t_in_nm) > p.max_input_torque_nm:
            over = Fault.OVERTORQUE_IN
        elif abs(out.t_out_nm) > p.max_output_torque_nm:
            over = Fault.OVERTORQUE_OUT
        if over == Fault.NONE:
            self._over_since = None
        else:  # a shaft torque peak (a shift) shorter than the debounce is no fault
            if self._over_since is None:
                self._over_since = t_s
            if t_s - self._over_since >= p.torque_debounce_s:
                return over
        if self.oil_c > p.max_oil_temperature_c:
            return Fault.OIL_TEMPERATURE
        return Fault.NONE

    def _trip(self, fault: Fault) -> None:
        self._armed = False
        self.mode = Mode.FAULT if fault != Fault.ESTOP else Mode.ESTOP
        if self.fault == Fault.NONE:
            self.fault = fault

    def scan(self, t_s: float, cmd: PlcInputs, out: PlantOutputs | None) -> PlcOutputs:
        """One scan: inputs and plant values in, drive commands out."""
        p = self.p
        dt = 0.0 if self._t is None else max(0.0, t_s - self._t)
        self._t = t_s
        if out is not None:  # the plant's sump temperature (plant/models/oil.py)
            self.oil_c = out.oil_temperature_c
        if self._last_beat is None or cmd.heartbeat != self._last_beat:
            self._watching = self._last_beat is not None or bool(self._watching)
            self._last_beat = cmd.heartbeat
            self._beat_t = t_s
        beat_ok = not self.watching or t_s - self._beat_t <= p.heartbeat_timeout_s
        reset_edge = cmd.reset and not self._prev_reset
        self._prev_reset = cmd.reset
        if not cmd.drives_enable:
            self._armed = True
        m = self.mode
        if cmd.estop:
            self._trip(Fault.ESTOP)
        elif m == Mode.ESTOP:
            if reset_edge:
                self.mode, self.fault = Mode.STANDBY, Fault.NONE
        elif m == Mode.FAULT:
            if reset_edge and self._interlock(t_s, out) == Fault.NONE and beat_ok:
                self.mode, self.fault = Mode.STANDBY, Fault.NONE
        elif m == Mode.OFF:
            if cmd.power_on:
                self.mode = Mode.STANDBY
        elif m == Mode.STANDBY:
            if not cmd.power_on:
                self.mode = Mode.OFF
            elif cmd.pump_on and cmd.guard_closed and beat_ok:
                self.mode = Mode.READY
        elif m == Mode.READY:
            if not beat_ok:
                self._trip(Fault.HEARTBEAT)
            elif not cmd.pump_on or not cmd.guard_closed:
                self.mode = Mode.STANDBY
            elif cmd.drives_enable and self._armed:
                self.mode = Mode.RUNNING
        elif m == Mode.RUNNING:
            trip = self._interlock(t_s, out)
            if not cmd.guard_closed:
                trip = Fault.GUARD_OPEN
            if not beat_ok:
                trip = trip or Fault.HEARTBEAT
            if trip != Fault.NONE:
                self._trip(trip)
            elif not cmd.drives_enable and abs(self.speed_sp) < p.zero_speed_rad_s:
                self.mode = Mode.READY
        return self._outputs(dt, cmd, out)

    def _outputs(self, dt: float, cmd: PlcInputs, out: PlantOutputs | None) -> PlcOutputs:
        p = self.p
        running = self.mode == Mode.RUNNING and cmd.drives_enable
        if running:
            self.drives_on = True
            if self.speed_sp != cmd.output_speed_set_rad_s:  # (at the set point most scans)
                self.speed_sp = _ramp(
                    self.speed_sp, cmd.output_speed_set_rad_s, p.speed_ramp_rad_s2 * dt
                )
            if self.torque_sp != cmd.input_torque_set_nm:
                self.torque_sp = _ramp(
                    self.torque_sp, cmd.input_torque_set_nm, p.torque_ramp_nm_s * dt
                )
        else:  # controlled (safe) stop
            self.torque_sp = 0.0
            self.speed_sp = _ramp(self.speed_sp, 0.0, p.stop_ramp_rad_s2 * dt)
            w = abs(out.w_out_rad_s) if out is not None else 0.0
            if abs(self.speed_sp) < p.zero_speed_rad_s and w < p.zero_speed_rad_s * 5:
                self.drives_on = False
        pump = cmd.pump_on and self.mode != Mode.ESTOP
        return PlcOutputs(self.drives_on, pump, self.torque_sp, self.speed_sp)

    def status_word(self, cmd: PlcInputs, out: PlantOutputs | None) -> int:
        """Status bits (ST_*) for the process image."""
        m = self.mode
        w = 0
        w |= ST_READY if m in (Mode.READY, Mode.RUNNING) else 0
        w |= ST_RUNNING if m == Mode.RUNNING else 0
        w |= ST_FAULT if m == Mode.FAULT else 0
        w |= ST_ESTOP if m == Mode.ESTOP else 0
        w |= ST_GUARD if cmd.guard_closed else 0
        w |= ST_PUMP if cmd.pump_on and m != Mode.ESTOP else 0
        w |= (
            ST_HEARTBEAT
            if self.watching
            and self._t is not None
            and self._t - self._beat_t <= self.p.heartbeat_timeout_s
            else 0
        )
        tol = self.p.at_speed_tolerance_rad_s
        if out is not None and m == Mode.RUNNING and abs(out.w_out_rad_s - self.speed_sp) <= tol:
            w |= ST_AT_SPEED
        return w


def _ramp(value: float, target: float, step: float) -> float:
    if target > value:
        return min(target, value + step)
    return max(target, value - step)


#: tag names of the PLC's commands (writable) and of its actual values (read-only)
INPUT_NAMES: tuple[str, ...] = tuple(PlcInputs.__dataclass_fields__)
VALUE_NAMES: tuple[str, ...] = (
    "status_word", "w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm", "oil_temperature_c",
    "fault_code", "mode", "ready", "running", "drives_on", "speed_sp_rad_s", "torque_sp_nm",
)  # fmt: skip
