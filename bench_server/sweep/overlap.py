"""The overlapping-upshift test procedure, in process: a tester inside the server's cycle.

The same steps and verdicts as the automation's ``overlap_upshift`` (automation/procedures.py)
against the same PLC, TCU (with its UDS server and routine 0x0201) and plant, on the virtual
clock of the cycle and without sockets: UDS requests go to the TCU's UDS server as bytes, the
PLC's commands are written into its inputs, the output torque is read from the cycle's plant
outputs.

Per variant (at least ``duration_s`` simulated, more if the steps need it, at most
``timeout_s``):

1. t = 0: the bench in its ``[start]`` state; the automation's init: power, pump, guard,
   drives enabled, the variant's output speed and input torque set points, the from-gear at
   ``hold_bar``; a heartbeat every 100 ms from then on (as the automation's thread);
2. once the PLC is RUNNING and the output speed within 2 rad/s of its set point (the init's
   ``speed_tolerance_rad_s``), ``settle_s`` of settling;
3. the output torque before the shift; UDS 10 03, 27 01/02 (key = seed XOR key mask),
   31 01 0201 (from, to, tau);
4. every cycle until the routine's final answer: the output torque's minimum and maximum, the
   friction work of C1 and C2, the tie-up time (``automation.strain.TieUp``: C1 holds the
   from-gear's ratio while C2's pressure is at or above ``tie_up_contact_bar``);
5. the final answer: status and synchronisation time; UDS 10 01 (the TCU takes its elements
   back) and the to-gear at ``hold_bar``; ``after_s`` (0.5 s, the automation's wait).

Verdicts (as the plan's ``[overlap_upshift]``): synchronised; synchronisation time within
[``sync_time_min_ms``, ``sync_time_max_ms``]; dip = before - min <= ``max_torque_dip_nm``;
peak = max - before <= ``max_torque_peak_nm``; tie-up time <= ``max_tie_up_ms`` (measured
from the speeds and C2's pressure with the automation's own :class:`~automation.strain.TieUp`,
so the two cannot drift apart); and the PLC RUNNING without a fault when the routine starts
and at the end (the automation's init checks the mode; a trip during the shift is a failed
test).  The row's ``failed`` names the checks that failed.  The automation samples over Modbus
every ~2 ms, this procedure every cycle: near a limit its dip and peak can be a little larger
than the automation's, its tie-up time different by about one sampling interval.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from automation.strain import TieUp
from bench_server.plc.program import Fault, Mode

if TYPE_CHECKING:
    from bench_server.station import Station

#: name -> (default, low, high); defaults are the smoke plan's (tested)
PARAMS: dict[str, tuple[float, float, float]] = {
    "tau_ms": (250.0, 0.0, 5000.0),
    "input_torque_nm": (50.0, -400.0, 400.0),
    "output_speed_rad_s": (100.0, 5.0, 600.0),
    "hold_bar": (12.0, 0.0, 16.0),
    "settle_s": (1.0, 0.05, 30.0),
    "duration_s": (3.0, 0.1, 120.0),
    "timeout_s": (10.0, 0.5, 600.0),
    "sync_time_min_ms": (100.0, 0.0, 65535.0),
    "sync_time_max_ms": (700.0, 0.0, 65535.0),
    "max_torque_dip_nm": (250.0, 0.0, 1e5),
    "max_torque_peak_nm": (900.0, 0.0, 1e5),
    "max_tie_up_ms": (8.0, 0.0, 1e5),
    "tie_up_contact_bar": (1.7, 0.01, 16.0),
}
ALIASES = {"tau": "tau_ms", "input_torque": "input_torque_nm", "speed": "output_speed_rad_s"}
#: parameters that must be whole numbers (they travel as integers in the UDS record)
INTEGER = frozenset({"tau_ms"})
#: the automation's init speed tolerance, its wait after the shift and its heartbeat period
AT_SPEED_RAD_S, AFTER_S, BEAT_S = 2.0, 0.5, 0.1
#: range of a UUT defect factor parameter ``<kind>.<element>`` (1.0 = the good element)
DEFECT_FACTOR = (0.05, 10.0)


def defect_params(
    kinds: dict[str, float | None], elements: tuple[str, ...]
) -> dict[str, tuple[float, float]]:
    """Return the defect factor parameters ``<kind>.<element>`` -> allowed range.

    Every defect kind with a factor (``bench_server.plant.defects.KINDS``) on every shift
    element: a sweep over ``slow_fill.K27=1:2:0.1`` asks at which severity the procedure
    catches the defect.
    """
    return {f"{k}.{e}": DEFECT_FACTOR for k, f in kinds.items() if f is not None for e in elements}


def defects_of(variant: dict[str, float]) -> dict[str, float]:
    """Return the defect factor parameters of a variant (the names with a dot)."""
    return {k: v for k, v in variant.items() if "." in k}


#: CSV columns of a result, in order
COLUMNS = (
    "variant", *PARAMS, "status", "synchronised", "sync_time_ms", "torque_before_nm",
    "torque_dip_nm", "torque_peak_nm", "tie_up_ms", "energy_c1_j", "energy_c2_j", "plc_mode",
    "fault_code",
    "shift_start_s", "simulated_s", "pass_synchronised", "pass_sync_time", "pass_torque_dip",
    "pass_torque_peak", "pass_tie_up", "pass_plc_running", "verdict", "failed", "error",
)  # fmt: skip


def gear_code(gear: str) -> int:
    """Gear name -> the routine's gear byte (R = 10)."""
    return 10 if gear == "R" else int(gear)


@dataclass
class OverlapUpshift:
    """One variant of the procedure, stepped by :func:`~bench_server.sweep.batch.run_chunk`."""

    values: dict[str, float]
    from_gear: str = "3"
    to_gear: str = "4"
    key_mask: int = 0x5A3C96E1
    keep_trace: bool = False
    phase: str = "start"  # start -> settle -> shift -> after -> done
    before_nm: float = 0.0
    t_min_nm: float = float("inf")
    t_max_nm: float = float("-inf")
    e_c1_j: float = 0.0
    e_c2_j: float = 0.0
    status: int | None = None
    sync_ms: int | None = None
    error: str = ""
    t_phase_s: float = 0.0  # when the present phase began
    t_shift_s: float = 0.0
    plc_ok_at_shift: bool = False
    tie: TieUp | None = None
    trace: list[tuple[float, ...]] = field(default_factory=list)
    _c: tuple[int, int] = (0, 0)
    _beat_s: float = 0.0
    _beat: int = 0

    @classmethod
    def with_defaults(cls, given: dict[str, float], **kw: Any) -> OverlapUpshift:
        """Make a variant: the given parameters over the defaults."""
        return cls({k: given.get(k, d) for k, (d, _, _) in PARAMS.items()}, **kw)

    def begin(self, s: Station) -> None:
        """Step 1 (before the first cycle)."""
        v = self.values
        for name in ("power_on", "pump_on", "guard_closed", "drives_enable"):
            s.write(name, 1.0)
        s.write("estop", 0.0)
        s.write("reset", 0.0)
        s.write("output_speed_set_rad_s", v["output_speed_rad_s"])
        s.write("input_torque_set_nm", v["input_torque_nm"])
        self._gear(s, self.from_gear)
        gears = s.params.train.gears
        off = set(gears[self.from_gear].elements) - set(gears[self.to_gear].elements)
        on = set(gears[self.to_gear].elements) - set(gears[self.from_gear].elements)
        names = s.params.train.element_names
        if len(off) == 1 and len(on) == 1:
            self._c = (names.index(off.pop()), names.index(on.pop()))
        ratio = float(gears[self.from_gear].ratio)
        self.tie = TieUp(ratio, v["tie_up_contact_bar"])

    def _gear(self, s: Station, gear: str) -> None:
        els = s.params.train.gears[gear].elements
        hold = self.values["hold_bar"]
        for n in s.params.train.element_names:
            s.set_param(f"pressure_bar.{n}", hold if n in els else 0.0)

    def _ask(self, s: Station, req: bytes) -> bytes | None:
        """One UDS request; the positive answer, or None with the error recorded."""
        replies = s.uds_request(req)
        if not replies:
            self.error = f"no answer to {req[:1].hex()}"
            return None
        r = replies[-1]
        if r[0] == 0x7F and not (len(r) >= 3 and r[2] == 0x78):
            self.error = f"NRC 0x{r[2]:02X} to service 0x{req[0]:02X}"
            return None
        return r

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.t_phase_s = phase, t

    def _at_speed(self, s: Station) -> bool:
        if s.plc_state()[0] != Mode.RUNNING:
            return False
        target = self.values["output_speed_rad_s"]
        if s.last is None:  # t = 0: the plant was reset rolling at the [start] speed
            return abs(s.inputs.output_speed_set_rad_s - target) < AT_SPEED_RAD_S
        return abs(s.last.w_out_rad_s - target) < AT_SPEED_RAD_S

    def before_cycle(self, s: Station) -> None:
        """Run steps 1-3 and 5: heartbeat, waiting for speed, settling, the shift, after it."""
        t = s.t_s
        if t - self._beat_s >= BEAT_S - 1e-9:
            self._beat_s = t
            self._beat = (self._beat + 1) & 0xFFFF
            s.write("heartbeat", float(self._beat))
        if self.phase == "start" and self._at_speed(s):
            self._enter("settle", t)
        if self.phase == "settle" and t - self.t_phase_s >= self.values["settle_s"] - 1e-9:
            self._shift(s)
        if self.phase == "after" and t - self.t_phase_s >= AFTER_S - 1e-9:
            self._enter("done", t)

    def _plc_ok(self, s: Station) -> bool:
        return s.plc_state() == (Mode.RUNNING, Fault.NONE)

    def _shift(self, s: Station) -> None:
        self._enter("shift", s.t_s)
        self.t_shift_s = s.t_s
        self.plc_ok_at_shift = self._plc_ok(s)
        self.before_nm = s.last.t_out_nm if s.last is not None else 0.0
        self.t_min_nm = self.t_max_nm = self.before_nm
        s.uds_out.clear()
        if self._ask(s, b"\x10\x03") is None:
            return self._abort(s)
        seed = self._ask(s, b"\x27\x01")
        if seed is None or len(seed) < 6:
            return self._abort(s)
        key = int.from_bytes(seed[2:6], "big") ^ self.key_mask
        if self._ask(s, b"\x27\x02" + key.to_bytes(4, "big")) is None:
            return self._abort(s)
        opts = bytes((gear_code(self.from_gear), gear_code(self.to_gear)))
        opts += int(self.values["tau_ms"]).to_bytes(2, "big")
        r = self._ask(s, b"\x31\x01\x02\x01" + opts)
        if r is None:
            return self._abort(s)
        if r[0] == 0x71:  # answered at once
            self._final(s, r)

    def _abort(self, s: Station) -> None:
        self._enter("done", s.t_s)

    def _final(self, s: Station, r: bytes) -> None:
        if len(r) >= 9:
            status, sync_ms, _tau = struct.unpack(">BHH", r[4:9])
            self.status, self.sync_ms = status, sync_ms
        else:
            self.error = f"short routine result {r.hex()}"
        self._ask(s, b"\x10\x01")
        self._gear(s, self.to_gear)
        self._enter("after", s.t_s)

    def after_cycle(self, s: Station) -> None:
        """Step 4: after each cycle's plant step."""
        out = s.last
        if out is None or self.phase != "shift":
            return
        t = out.t_out_nm
        self.t_min_nm = min(self.t_min_nm, t)
        self.t_max_nm = max(self.t_max_nm, t)
        i1, i2 = self._c
        dt = s.params.cycle_s
        self.e_c1_j += abs(out.element_torque_nm[i1] * out.slip_rad_s[i1]) * dt
        self.e_c2_j += abs(out.element_torque_nm[i2] * out.slip_rad_s[i2]) * dt
        if self.tie is not None:
            self.tie.add(s.t_s, out.w_in_rad_s, out.w_out_rad_s, out.pressures_bar[i2])
        if self.keep_trace:
            self.trace.append(
                (s.t_s - self.t_shift_s, out.pressures_bar[i1], out.pressures_bar[i2], t,
                 out.w_in_rad_s, out.element_torque_nm[i1], out.element_torque_nm[i2])
            )  # fmt: skip
        while s.uds_out:
            r = s.uds_out.popleft()
            if r[:4] == b"\x71\x01\x02\x01":
                self._final(s, r)
                return
            if r[0] == 0x7F and r[2] != 0x78:
                self.error = f"NRC 0x{r[2]:02X} to the routine"
                self._abort(s)
                return

    def done(self, s: Station) -> bool:
        """Tell whether the variant is over.

        Over: its steps done and ``duration_s`` simulated, or ``timeout_s`` reached.
        """
        t = s.t_s + 1e-9
        if self.phase == "done":
            return t >= self.values["duration_s"]
        return t >= self.values["timeout_s"]

    def result(self, s: Station, index: int) -> dict[str, Any]:
        """Return the variant's row (:data:`COLUMNS`)."""
        v = self.values
        if self.phase != "done" and not self.error:
            waiting = {"start": "for the output speed", "settle": "while settling",
                       "shift": "in the routine", "after": "after the shift"}  # fmt: skip
            self.error = f"timed out {waiting[self.phase]} (timeout_s {v['timeout_s']:g})"
        synced = self.status == 0
        sync = float(self.sync_ms) if synced and self.sync_ms is not None else None
        measured = self.t_min_nm != float("inf")
        dip = self.before_nm - self.t_min_nm if measured else None
        peak = self.t_max_nm - self.before_nm if measured else None
        tie = self.tie.ms if measured and self.tie is not None else None
        checks = {
            "pass_synchronised": synced,
            "pass_sync_time": sync is not None
            and v["sync_time_min_ms"] <= sync <= v["sync_time_max_ms"],
            "pass_torque_dip": dip is not None and dip <= v["max_torque_dip_nm"],
            "pass_torque_peak": peak is not None and peak <= v["max_torque_peak_nm"],
            "pass_tie_up": tie is not None and tie <= v["max_tie_up_ms"],
            "pass_plc_running": self.plc_ok_at_shift and self._plc_ok(s),
        }
        return {
            "variant": index,
            **v,
            "status": self.status,
            "synchronised": synced,
            "sync_time_ms": sync,
            "torque_before_nm": self.before_nm,
            "torque_dip_nm": dip,
            "torque_peak_nm": peak,
            "tie_up_ms": tie,
            "energy_c1_j": self.e_c1_j,
            "energy_c2_j": self.e_c2_j,
            "plc_mode": int(s.plc_state()[0]),
            "fault_code": int(s.plc_state()[1]),
            "shift_start_s": round(self.t_shift_s, 9) if self.phase != "start" else None,
            "simulated_s": round(s.t_s, 9),
            **checks,
            "verdict": "pass" if all(checks.values()) and not self.error else "fail",
            "failed": " ".join(k.removeprefix("pass_") for k, ok in checks.items() if not ok),
            "error": self.error,
        }
