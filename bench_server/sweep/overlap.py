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

The TCU times tau in routine 0x0201 here (``--procedure routine``, the default);
:class:`~bench_server.sweep.overlap_timed.OverlapUpshiftTimed` times it itself over CAN.  Both
talk to the station through :mod:`bench_server.sweep.comm` (perfect without communication
factors); a communication error makes the verdict ``error``, not ``fail``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from automation.strain import TieUp
from bench_server.plc.program import Fault, Mode
from bench_server.sweep import comm as comm_mod
from bench_server.sweep.comm import Comm
from bench_server.sweep.shift_params import PARAMS, gear_code, ns

if TYPE_CHECKING:
    from bench_server.station import Station

#: the automation's init speed tolerance, its wait after the shift and its heartbeat period
AT_SPEED_RAD_S, AFTER_S, BEAT_S = 2.0, 0.5, 0.1
#: the tester's UDS timing: P2 (answer or 0x78 within), P2* (after a 0x78), attempts per request
P2_S, P2_STAR_S, UDS_ATTEMPTS = 0.2, 5.0, 3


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
        now = ns(s.t_s)
        self._attempts += 1
        self._pending = False
        self._deadline_ns = now + ns(P2_S)
        self.comm.uds_req.send(now, self._req)

    def _pump(self, s: Station) -> None:
        """Move what is due: requests to the station, its answers to the tester; P2 timeouts."""
        c, now = self.comm, ns(s.t_s)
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
                self._deadline_ns = ns(s.t_s) + ns(P2_STAR_S)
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
        c, now = self.comm, ns(s.t_s)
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
