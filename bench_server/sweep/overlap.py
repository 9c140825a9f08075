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

Two timings of the same shift (``--procedure``): :class:`OverlapUpshift` (``routine``, the
default) lets the TCU time tau in routine 0x0201; :class:`OverlapUpshiftTimed` (``timed``)
times it itself, like the paper's automation, and commands the pressures by CAN command
frames.  Both talk to the station through the links of :mod:`bench_server.sweep.comm`: a
perfect link without communication factors, which gives the rows of a sweep without them.
A communication error (a UDS request unanswered after its retries, a TCU command timeout)
makes the row's verdict ``error``, not ``fail``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from automation.strain import TieUp
from bench_server.ecu.uds.routines import OverlapShiftRoutine
from bench_server.plc.program import Fault, Mode
from bench_server.sweep import comm as comm_mod
from bench_server.sweep.comm import Comm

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


#: the tester's UDS timing: P2 (answer or 0x78 within), P2* (after a 0x78), attempts per request
P2_S, P2_STAR_S, UDS_ATTEMPTS = 0.2, 5.0, 3
#: the automation's cyclic command frames: every 10 ms, and at once on a change
COMMAND_PERIOD_S = 0.01
#: the procedures: the TCU-timed routine 0x0201, or timed by the procedure over CAN
PROCEDURES = ("routine", "timed")
#: the timed procedure does what routine 0x0201 does, with the routine's own settings
SHIFT_BAR = OverlapShiftRoutine.shift_pressure_bar
ADJUST_S = OverlapShiftRoutine.adjust_delay_s
SYNC_TOLERANCE = OverlapShiftRoutine.sync_tolerance
SYNC_TIMEOUT_S = OverlapShiftRoutine.timeout_s
TIMED_OUT = "the TCU reported a command timeout (its safe state: zero pressure)"


def _ns(t_s: float) -> int:
    return round(t_s * 1e9)


#: CSV columns of a result, in order
COLUMNS = (
    "variant", *PARAMS, "status", "synchronised", "sync_time_ms", "torque_before_nm",
    "torque_dip_nm", "torque_peak_nm", "tie_up_ms", "energy_c1_j", "energy_c2_j", "plc_mode",
    "fault_code",
    "shift_start_s", "simulated_s", "pass_synchronised", "pass_sync_time", "pass_torque_dip",
    "pass_torque_peak", "pass_tie_up", "pass_plc_running", "verdict", "failed", "error",
)  # fmt: skip
#: more columns when the procedure is timed or a communication factor is given (after
#: ``variant``): the procedure, every factor, the realised tau, frames and UDS messages lost
COMM_COLUMNS = (
    "procedure", *comm_mod.FACTORS, "tau_realised_ms", "can_frames_lost", "uds_lost",
)  # fmt: skip


def gear_code(gear: str) -> int:
    """Gear name -> the routine's gear byte (R = 10)."""
    return 10 if gear == "R" else int(gear)


@dataclass
class OverlapUpshift:
    """One variant of the procedure, stepped by :func:`~bench_server.sweep.batch.run_chunk`.

    Everything it sends and receives goes through :attr:`comm` (a perfect link without
    communication factors: what is sent arrives in the same cycle).
    """

    values: dict[str, float]
    from_gear: str = "3"
    to_gear: str = "4"
    key_mask: int = 0x5A3C96E1
    keep_trace: bool = False
    comm: Comm = field(default_factory=lambda: Comm(comm_mod.factors_of({})))
    comm_columns: bool = False  # the row carries COMM_COLUMNS
    phase: str = "start"  # start -> settle -> shift -> after -> done
    before_nm: float = 0.0
    t_min_nm: float = float("inf")
    t_max_nm: float = float("-inf")
    e_c1_j: float = 0.0
    e_c2_j: float = 0.0
    status: int | None = None
    sync_ms: int | None = None
    tau_ms: float | None = None  # the tau the shift ran with (routine: its record)
    error: str = ""
    comm_error: bool = False  # the error is the link's: no verdict (row verdict "error")
    t_phase_s: float = 0.0  # when the present phase began
    t_shift_s: float = 0.0
    plc_ok_at_shift: bool = False
    tie: TieUp | None = None
    trace: list[tuple[float, ...]] = field(default_factory=list)
    _c: tuple[int, int] = (0, 0)
    _beat_s: float = 0.0
    _beat: int = 0
    # the tester's one outstanding UDS request, its attempts, P2 deadline, continuation
    _req: bytes | None = None
    _attempts: int = 0
    _deadline_ns: int = 0
    _pending: bool = False  # a 0x78 came for it
    _then: Any = None

    procedure = "routine"

    @classmethod
    def with_defaults(cls, given: dict[str, float], **kw: Any) -> OverlapUpshift:
        """Make a variant: the given parameters over the defaults.

        Communication factors among ``given`` (:data:`bench_server.sweep.comm.FACTORS`) set
        up :attr:`comm` and the row's communication columns.
        """
        values = {k: given.get(k, d) for k, (d, _, _) in PARAMS.items()}
        factors = {k: v for k, v in given.items() if k in comm_mod.FACTORS}
        kw.setdefault("comm_columns", bool(factors) or cls.procedure != "routine")
        return cls(values, comm=Comm(comm_mod.factors_of(factors)), **kw)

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

    # -- the UDS tester: one request at a time, P2 timeout and retry ----------------------
    def _send_uds(self, s: Station, req: bytes, then: Any = None) -> None:
        """Send ``req``; ``then(s, answer)`` gets its positive answer."""
        self._req, self._attempts, self._then = req, 0, then
        self._transmit(s)

    def _transmit(self, s: Station) -> None:
        now = _ns(s.t_s)
        self._attempts += 1
        self._pending = False
        self._deadline_ns = now + _ns(P2_S)
        self.comm.uds_req.send(now, self._req)

    def _pump(self, s: Station) -> None:
        """Move what is due: requests to the station, its answers to the tester; P2 timeouts."""
        c, now = self.comm, _ns(s.t_s)
        while True:
            moved = False
            for req in c.uds_req.due(now):
                moved = True
                for r in s.uds_request(req):
                    c.uds_rsp.send(now, r)
            for r in c.uds_rsp.due(now):
                moved = True
                self._answer(s, r)
            if moved:
                continue
            req = self._req
            if req is None or now < self._deadline_ns:
                return
            if self._attempts < UDS_ATTEMPTS:
                self._transmit(s)  # a real tester's retry
                continue
            self._req = None
            p2 = P2_STAR_S if self._pending else P2_S
            self._fail(
                s, f"no answer to {req[:1].hex()} in {UDS_ATTEMPTS} attempts (P2 {p2:g} s)", True
            )
            return

    def _answer(self, s: Station, r: bytes) -> None:
        req = self._req
        if req is None or not r:
            return  # an answer to a request given up, or a repeated one
        if r[0] == 0x7F and len(r) >= 3 and r[1] == req[0]:
            if r[2] == 0x78:  # response pending: wait P2*
                self._pending = True
                self._deadline_ns = _ns(s.t_s) + _ns(P2_STAR_S)
                return
            self._req = None
            where = "the routine" if self._pending else f"service 0x{req[0]:02X}"
            retried = self._attempts > 1  # e.g. 27 02 again after its answer was lost
            again = f" (attempt {self._attempts})" if retried else ""
            self._fail(s, f"NRC 0x{r[2]:02X} to {where}{again}", retried)
        elif r[0] == req[0] + 0x40:
            self._req = None
            if self._then is not None:
                self._then(s, r)

    def _fail(self, s: Station, error: str, comm_error: bool = False) -> None:
        if not self.error:
            self.error, self.comm_error = error, comm_error
        if self.phase == "shift":
            self._abort(s)

    # -- the steps ---------------------------------------------------------------------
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
        self._step(s)
        if self.phase == "after" and t - self.t_phase_s >= AFTER_S - 1e-9:
            self._enter("done", t)
        self._commands(s)
        self._pump(s)

    def _step(self, s: Station) -> None:
        """Time the shift by the procedure (the routine's timing is the TCU's)."""

    def _commands(self, s: Station) -> None:
        """Send and deliver the procedure's CAN command frames (the routine sends none)."""

    def _plc_ok(self, s: Station) -> bool:
        return s.plc_state() == (Mode.RUNNING, Fault.NONE)

    def _start_shift(self, s: Station) -> None:
        self._enter("shift", s.t_s)
        self.t_shift_s = s.t_s
        self.plc_ok_at_shift = self._plc_ok(s)
        self.before_nm = s.last.t_out_nm if s.last is not None else 0.0
        self.t_min_nm = self.t_max_nm = self.before_nm

    def _shift(self, s: Station) -> None:
        self._start_shift(s)
        s.uds_out.clear()
        self._send_uds(s, b"\x10\x03", self._session)

    def _seed(self, s: Station, seed: bytes) -> None:
        if len(seed) < 6:
            return self._fail(s, f"short seed {seed.hex()}")
        key = int.from_bytes(seed[2:6], "big") ^ self.key_mask
        self._send_uds(s, b"\x27\x02" + key.to_bytes(4, "big"), self._routine)
        return None

    def _session(self, s: Station, _r: bytes) -> None:
        self._send_uds(s, b"\x27\x01", self._seed)

    def _routine(self, s: Station, _r: bytes) -> None:
        opts = bytes((gear_code(self.from_gear), gear_code(self.to_gear)))
        opts += int(self.values["tau_ms"]).to_bytes(2, "big")
        self._send_uds(s, b"\x31\x01\x02\x01" + opts, self._final)

    def _abort(self, s: Station) -> None:
        self._enter("done", s.t_s)

    def _final(self, s: Station, r: bytes) -> None:
        if r[:4] != b"\x71\x01\x02\x01":
            return self._fail(s, f"unexpected answer {r.hex()} to the routine")
        if len(r) >= 9:
            status, sync_ms, tau = struct.unpack(">BHH", r[4:9])
            self.status, self.sync_ms, self.tau_ms = status, sync_ms, float(tau)
        else:
            self.error = f"short routine result {r.hex()}"
        self._send_uds(s, b"\x10\x01")
        self._gear(s, self.to_gear)
        self._enter("after", s.t_s)
        return None

    def after_cycle(self, s: Station) -> None:
        """Step 4: after each cycle's plant step."""
        out = s.last
        if out is None:
            return
        i1, i2 = self._c
        if self.phase == "shift":  # the plant's own figures, not what the procedure samples
            dt = s.params.cycle_s
            self.e_c1_j += abs(out.element_torque_nm[i1] * out.slip_rad_s[i1]) * dt
            self.e_c2_j += abs(out.element_torque_nm[i2] * out.slip_rad_s[i2]) * dt
            if self.keep_trace:
                self.trace.append(
                    (s.t_s - self.t_shift_s, out.pressures_bar[i1], out.pressures_bar[i2],
                     out.t_out_nm, out.w_in_rad_s, out.element_torque_nm[i1],
                     out.element_torque_nm[i2])
                )  # fmt: skip
        # the procedure samples every cycle (a TCU timeout counts in any phase); what it
        # measures counts during the shift (_sample)
        c, now = self.comm, _ns(s.t_s)
        sample = (out.t_out_nm, out.w_in_rad_s, out.w_out_rad_s, out.pressures_bar[i2])
        c.samples.send(now, (sample, s.tcu.timed_out))
        for got, timed_out in c.samples.due(now):
            self._sample(s, got, timed_out)
        while s.uds_out:
            c.uds_rsp.send(now, s.uds_out.popleft())
        self._pump(s)

    def _sample(self, s: Station, got: tuple[float, ...], timed_out: bool) -> None:
        """One sample of the bench's values as the procedure sees it (now)."""
        if self.phase != "shift":
            return
        t, w_in, w_out, p_c2 = got
        self.t_min_nm = min(self.t_min_nm, t)
        self.t_max_nm = max(self.t_max_nm, t)
        if self.tie is not None:
            self.tie.add(s.t_s, w_in, w_out, p_c2)

    def done(self, s: Station) -> bool:
        """Tell whether the variant is over.

        Over: its steps done, no UDS answer awaited and ``duration_s`` simulated, or
        ``timeout_s`` reached.
        """
        t = s.t_s + 1e-9
        if self.phase == "done" and self._req is None:
            return t >= self.values["duration_s"]
        return t >= self.values["timeout_s"]

    def _tau_realised_ms(self) -> float | None:
        return self.tau_ms

    def result(self, s: Station, index: int) -> dict[str, Any]:
        """Return the variant's row (:data:`COLUMNS`, and :data:`COMM_COLUMNS` if asked)."""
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
        extra: dict[str, Any] = {}
        if self.comm_columns:
            c = self.comm
            extra = {
                "procedure": self.procedure,
                **c.factors,
                "tau_realised_ms": self._tau_realised_ms(),
                "can_frames_lost": sum(link.lost for link in c.can.values()),
                "uds_lost": c.uds_req.lost + c.uds_rsp.lost,
            }
        # an error of the link is no verdict on the unit; the others fail, as they always did
        ok = all(checks.values()) and not self.error
        verdict = "error" if self.comm_error else "pass" if ok else "fail"
        return {
            "variant": index,
            **extra,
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
            "verdict": verdict,
            "failed": " ".join(k.removeprefix("pass_") for k, ok in checks.items() if not ok),
            "error": self.error,
        }


@dataclass
class OverlapUpshiftTimed(OverlapUpshift):
    """The same shift timed by the procedure itself, as the paper's automation does.

    Instead of routine 0x0201 the procedure commands the element pressures over CAN (the
    station's EOL command frames, :func:`~bench_server.io.can_matrix.encode_command`, every
    10 ms and at once on a change), from ``begin`` on: t0 C2 at the routine's shift
    pressure, t0 + tau C1 released, synchronisation (the bench's speeds within the
    routine's tolerance of the to-gear's ratio) measured from its samples, 100 ms later the
    to-gear at ``hold_bar``; no synchronisation within the routine's 3 s is status 1.
    A TCU command timeout seen in the samples (the status frame's ``CmdTimeout``) makes the
    row an error.
    """

    procedure = "timed"
    _p: list[float] = field(default_factory=list)  # pressure commands, bar
    _version: int = 0  # of the command; every change is a new one
    _dirty: bool = False
    _next_send_ns: int = 0
    _counter: int = 0
    _msgs: list[tuple[str, int, list[tuple[str, str]]]] = field(default_factory=list)
    _arrived: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    _v_apply: int | None = None
    _v_release: int | None = None
    _release_ns: int = 0
    _released: bool = False
    _synced_ns: int | None = None
    _ending: bool = False
    _timed_out_seen: bool = False
    _tau: float | None = None

    def begin(self, s: Station) -> None:
        """Step 1, with the command frames taking over from the station's manual command."""
        mx: Any = s.matrix
        if mx is None:
            raise ValueError("the timed procedure needs the station's CAN matrix")
        groups: dict[str, tuple[int, list[tuple[str, str]]]] = {}
        for name, (msg, sig) in mx.rx_map.items():
            groups.setdefault(msg.name, (msg.frame_id, []))[1].append((name, sig.name))
        self._msgs = [(m, fid, sigs) for m, (fid, sigs) in groups.items()]
        self._p = [0.0] * len(s.params.train.element_names)
        super().begin(s)

    def _set(self, pressures: dict[int, float]) -> int:
        for k, v in pressures.items():
            self._p[k] = v
        self._version += 1
        self._dirty = True
        return self._version

    def _gear(self, s: Station, gear: str) -> None:
        els = s.params.train.gears[gear].elements
        hold = self.values["hold_bar"]
        names = s.params.train.element_names
        self._set({k: hold if n in els else 0.0 for k, n in enumerate(names)})

    def _signal(self, name: str, names: tuple[str, ...]) -> float:
        if name.startswith("pressure_bar."):
            return self._p[names.index(name.removeprefix("pressure_bar."))]
        return {"pump_enable": 1.0, "eol_mode": 1.0}.get(name, 0.0)

    def _commands(self, s: Station) -> None:
        from bench_server.io.can_matrix import encode_command

        now = _ns(s.t_s)
        mx: Any = s.matrix
        if self._dirty or now >= self._next_send_ns:
            names = s.params.train.element_names
            for i, (msg, fid, sigs) in enumerate(self._msgs):
                values = {sig: self._signal(name, names) for name, sig in sigs}
                data = encode_command(mx, msg, values, self._counter)
                self.comm.can_link(i, fid).send(now, (fid, data, self._version))
            self._counter += 1
            self._next_send_ns = now + _ns(COMMAND_PERIOD_S)
            self._dirty = False
        for i, (_msg, fid, _sigs) in enumerate(self._msgs):
            for fid_, data, version in self.comm.can_link(i, fid).due(now):
                s.receive(fid_, data)
                seen = self._arrived.setdefault(fid_, [])
                if not seen or version > seen[-1][0]:
                    seen.append((version, now))

    def _shift(self, s: Station) -> None:
        self._start_shift(s)
        self._v_apply = self._set({self._c[1]: SHIFT_BAR})
        self._release_ns = _ns(s.t_s) + _ns(self.values["tau_ms"] / 1000.0)
        self.tau_ms = self.values["tau_ms"]

    def _step(self, s: Station) -> None:
        if self.phase != "shift":
            return
        now, t0 = _ns(s.t_s), _ns(self.t_shift_s)
        if not self._released and now >= self._release_ns:
            self._v_release = self._set({self._c[0]: 0.0})
            self._released = True
        if self._synced_ns is not None and now >= self._synced_ns + _ns(ADJUST_S):
            self.status, self.sync_ms = 0, round((self._synced_ns - t0) / 1e6)
        elif self._synced_ns is None and now - t0 > _ns(SYNC_TIMEOUT_S):
            self.status, self.sync_ms = 1, 0xFFFF
        else:
            return
        self._gear(s, self.to_gear)
        self._ending = True

    def after_cycle(self, s: Station) -> None:
        """Step 4, and the end of the shift once the to-gear is commanded."""
        super().after_cycle(s)
        if self._ending and self.phase == "shift":
            self._ending = False
            self._enter("after", s.t_s)

    def _sample(self, s: Station, got: tuple[float, ...], timed_out: bool) -> None:
        self._timed_out_seen |= timed_out
        super()._sample(s, got, timed_out)
        if self.phase != "shift" or not self._released or self._synced_ns is not None:
            return
        _t, w_in, w_out, _p = got
        to = float(s.params.train.gears[self.to_gear].ratio)
        if abs(w_out) > 1.0 and abs(w_in / w_out - to) <= SYNC_TOLERANCE * abs(to):
            self._synced_ns = _ns(s.t_s)

    def _first_arrival(self, element: int, version: int | None, s: Station) -> int | None:
        if version is None:
            return None
        mx: Any = s.matrix
        name = s.params.train.element_names[element]
        fid = mx.rx_map[f"pressure_bar.{name}"][0].frame_id
        return next((t for v, t in self._arrived.get(fid, []) if v >= version), None)

    def _tau_realised_ms(self) -> float | None:
        return self._tau

    def result(self, s: Station, index: int) -> dict[str, Any]:
        """Return the row, with the realised tau: from the apply's arrival to the release's."""
        if self._timed_out_seen and not self.error:
            self.error, self.comm_error = TIMED_OUT, True
        apply = self._first_arrival(self._c[1], self._v_apply, s)
        release = self._first_arrival(self._c[0], self._v_release, s)
        self._tau = None if apply is None or release is None else (release - apply) / 1e6
        return super().result(s, index)
