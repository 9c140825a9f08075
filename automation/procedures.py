"""The EOL procedures, run in real time against the bench; each returns a verdict per step.

* ``init``: PLC to Running (power, pump, guard, reset edge, drives), output speed control at
  the plan's speed, input torque applied, the start gear engaged over CAN.
* ``ratio_check`` (+ ``pressure_check`` from the same pass): per gear, its elements at the hold
  pressure over CAN; after settling, R_T = w_in / w_out from the bench's dyno speeds (Modbus)
  against the design ratio, and every engaged element's measured pressure against the command.
* ``plateau_check``: UDS routine 0x0202 per element (slow pressure ramp in the TCU): apply and
  release plateau levels against limits (paper 2.1).
* ``overlap_upshift``: UDS routine 0x0201 with sleep time tau (paper 3): synchronisation time,
  output-torque strain and the off-going element's tie-up time (``automation.strain``).
* ``overlap_upshift_timed``: the same shift timed by the automation (paper 3, as the paper's
  automation did it): the element pressures in the CAN command frames, tau by its own sleep;
  the same verdicts from the bench's signals, and the tau it realised on the bus.
* ``load_reversal``: in a gear at reduced pressure, +T then -T on the input: R_T must hold
  (no element slips; paper 2.3).
* ``speed_sensors``: the TCU's own speed signals (CAN) against the bench's (Modbus).
* ``oil_check``: precondition: the oil conditioned to the plan's temperature (Modbus).
* ``drag_test``: per gear, input torque 0 and the output speed-controlled: the drag torque
  referred to the input, against a limit per gear.
* ``park_lock``: in neutral, UDS 0x0203: P seats at crawl speed, holds the output machine's
  push, releases under that load, and ratchets (never seats) well above the ratchet speed.
* ``pump_check``: electric pump off, input at a low speed: the line pressure the mechanical
  pump holds.
"""

from __future__ import annotations

import statistics
import struct
import threading
import time
from typing import TYPE_CHECKING

from automation.bench import BenchError
from automation.report import Procedure, Step
from automation.strain import TieUp

if TYPE_CHECKING:
    from collections.abc import Callable

    from automation.bench import Bench

RPM = 60.0 / (2.0 * 3.141592653589793)
MODE_RUNNING, MODE_FAULT, MODE_ESTOP = 3, 4, 5


def _wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def init(b: Bench) -> list[Step]:
    """Bring the bench to Running at the plan's operating point."""
    p = b.plan.init
    plc = b.plc
    b.tcu.gear(p.gear, p.hold_bar)
    plc.output_speed(p.output_speed_rad_s)
    plc.input_torque(p.input_torque_nm)
    for coil in ("power_on", "pump_on", "guard_closed"):
        plc.set(coil, True)
    plc.set("estop", False)
    plc.set("drives_enable", False)
    time.sleep(0.3)  # the heartbeat is alive by now: a reset can clear a watchdog fault
    for _ in range(5):  # a rising edge of reset clears a latched fault (or e-stop)
        if plc.actuals().mode not in (MODE_FAULT, MODE_ESTOP):
            break
        plc.set("reset", True)
        time.sleep(0.1)
        plc.set("reset", False)
        time.sleep(0.1)
    plc.set("drives_enable", True)
    running = _wait_for(lambda: plc.actuals().mode == MODE_RUNNING, p.timeout_s)
    at_speed = _wait_for(
        lambda: abs(plc.actuals().w_out_rad_s - p.output_speed_rad_s) < p.speed_tolerance_rad_s,
        p.timeout_s,
    )
    time.sleep(p.settle_s)  # the speed controller settles after the ramp
    a = plc.actuals()
    return [
        Step("mode running", float(a.mode), MODE_RUNNING, MODE_RUNNING,
             message="" if running else f"fault code {a.fault_code}"),
        Step("output speed", a.w_out_rad_s, p.output_speed_rad_s - p.speed_tolerance_rad_s,
             p.output_speed_rad_s + p.speed_tolerance_rad_s, "rad/s",
             "" if at_speed else "not at speed in time"),
    ]  # fmt: skip


TIMED_OUT = "the TCU reported a command timeout (its safe state: zero pressure) meanwhile"


def _ratio(b: Bench, seconds: float) -> tuple[float, dict[str, float]]:
    r, p, _ = _window(b, seconds)
    return r, p


def _window(b: Bench, seconds: float) -> tuple[float, dict[str, float], bool]:
    """Mean ratio and pressures over ``seconds``; whether the TCU reported a timeout then."""
    timeouts = b.tcu.timeouts_reported
    rs, ps = [], []
    for a in b.sample(seconds):
        if abs(a.w_out_rad_s) > 1.0:
            rs.append(a.w_in_rad_s / a.w_out_rad_s)
        ps.append(a.pressures_bar)
    if not rs:
        raise BenchError("output not turning: no ratio")
    mean_p = {e: statistics.fmean(p[e] for p in ps) for e in ps[0]}
    return statistics.fmean(rs), mean_p, b.tcu.timeouts_reported != timeouts


def _steady(
    b: Bench, settle_s: float, sample_s: float, tolerance: float, timeout_s: float
) -> tuple[float, dict[str, float], bool]:
    """Wait ``settle_s``, then sample until two windows agree within ``tolerance / 4``.

    A window in which the TCU reported a command timeout is no steady state (its elements
    were commanded to zero); the result says whether the last window had one.
    """
    b.wait(settle_s)
    r, p, bad = _window(b, sample_s)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        r2, p2, bad2 = _window(b, sample_s)
        if not (bad or bad2) and abs(r2 - r) <= abs(r) * tolerance / 4:
            return r2, p2, False
        r, p, bad = r2, p2, bad2
    return r, p, bad


def ratio_and_pressures(b: Bench) -> tuple[list[Step], list[Step]]:
    """Ratio check in every plan gear; the measured pressures of the same pass."""
    c = b.plan.ratio_check
    ratios, pressures = [], []
    for g in c.gears:
        b.tcu.gear(g, c.hold_bar)
        r, p, timed_out = _steady(b, c.settle_s, c.sample_s, c.tolerance, c.steady_timeout_s)
        msg = TIMED_OUT if timed_out else ""
        design = b.plan.ratios[g]
        lo, hi = sorted((design * (1 - c.tolerance), design * (1 + c.tolerance)))
        ratios.append(Step(f"gear {g} ratio", r, lo, hi, message=msg))
        for e in b.plan.gears[g]:
            pressures.append(
                Step(f"gear {g} {e} pressure", p[e], c.hold_bar - c.pressure_tolerance_bar,
                     c.hold_bar + c.pressure_tolerance_bar, "bar", msg)
            )  # fmt: skip
    b.tcu.gear(b.plan.init.gear, b.plan.init.hold_bar)
    b.wait(c.settle_s)
    return ratios, pressures


def _unlocked(client: object) -> None:
    client.change_session(3)  # type: ignore[attr-defined]
    client.unlock_security_access(1)  # type: ignore[attr-defined]


def plateau_check(b: Bench) -> list[Step]:
    """UDS 0x0202 on each plan element: apply and release plateau levels and slopes."""
    c = b.plan.plateau_check
    steps = []
    with b.tcu.uds() as client:
        _unlocked(client)
        for e in c.elements:
            k = b.plan.elements.index(e)
            resp = client.start_routine(0x0202, data=bytes((k,)))
            rec = resp.service_data.routine_status_record
            status, a_mbar, a_slope, r_mbar, r_slope = struct.unpack(">BHhHh", rec)
            ok = status == 0
            msg = "" if ok else "no plateau found"
            for label, v, lim, unit in (
                ("apply plateau", a_mbar / 1e3, c.apply_bar, "bar"),
                ("apply slope", a_slope / 1e3, c.apply_slope_bar_s, "bar/s"),
                ("release plateau", r_mbar / 1e3, c.release_bar, "bar"),
                ("release slope", r_slope / 1e3, c.release_slope_bar_s, "bar/s"),
            ):
                steps.append(Step(f"{e} {label}", v if ok else None, *lim, unit, msg))
        client.change_session(1)  # back to default: the TCU takes its elements back
    return steps


def overlap_upshift(b: Bench) -> list[Step]:
    """UDS 0x0201: the overlapping upshift with the plan's tau; sync time and strain."""
    c = b.plan.overlap_upshift
    code = {"R": 10}
    b.tcu.gear(c.from_gear, b.plan.init.hold_bar)
    oil = _conditioned(b, "oil temperature before the shift")  # the fill time depends on it
    b.wait(1.0)
    before = b.plc.actuals().t_out_nm
    torques: list[float] = []
    (on,) = set(b.plan.gears[c.to_gear]) - set(b.plan.gears[c.from_gear])
    tie = TieUp(b.plan.ratios[c.from_gear], c.tie_up_contact_bar)
    done = threading.Event()

    def watch() -> None:  # the drivetrain's strain: output torque, tie-up (speeds, pressure)
        while not done.is_set():
            try:
                a = b.plc.actuals()
            except BenchError:
                return
            torques.append(a.t_out_nm)
            tie.add(time.monotonic(), a.w_in_rad_s, a.w_out_rad_s, a.pressures_bar[on])
            time.sleep(0.001)  # ~2 ms per sample: the tie-up is measured to one interval

    watcher = threading.Thread(target=watch, name="strain", daemon=True)
    with b.tcu.uds() as client:
        _unlocked(client)
        gears = (
            code.get(c.from_gear, 0) or int(c.from_gear),
            code.get(c.to_gear, 0) or int(c.to_gear),
        )
        watcher.start()
        try:
            resp = client.start_routine(0x0201, data=bytes(gears) + c.tau_ms.to_bytes(2, "big"))
        finally:
            done.set()
            watcher.join(2.0)
        status, sync_ms, _tau = struct.unpack(">BHH", resp.service_data.routine_status_record)
        client.change_session(1)  # ends the routine's element overrides
    b.tcu.gear(c.to_gear, b.plan.init.hold_bar)
    b.wait(0.5)
    return [
        oil,
        Step(f"{c.from_gear}->{c.to_gear} tau {c.tau_ms} ms synchronised", float(status == 0),
             1.0, 1.0),
        Step("synchronisation time", float(sync_ms) if status == 0 else None,
             *c.sync_time_ms, "ms"),
        # strain: how far the output torque left its value before the shift, either way
        Step("output torque dip", before - min(torques) if torques else None,
             None, c.max_torque_dip_nm, "N*m"),
        Step("output torque peak", max(torques) - before if torques else None,
             None, c.max_torque_peak_nm, "N*m"),
        # the off-going element held the from-gear while the on-coming one pressed
        Step("off-going tie-up time", tie.ms if torques else None, None, c.max_tie_up_ms, "ms"),
    ]  # fmt: skip


def overlap_upshift_timed(b: Bench) -> list[Step]:
    """Run the overlapping upshift with the automation's own timing (paper 3, Fig. 13).

    The from-gear at ``hold_bar``; t0: the on-coming C2 at ``shift_bar`` (the off-going C1
    still at ``hold_bar``); sleep tau (a monotonic deadline from t0's command); C1 to 0; once
    w_in / w_out (Modbus) is within ``sync_tolerance`` of R_to, ``adjust_delay_s`` later C2 to
    ``hold_bar``. The pressures go out in the cyclic EOL_Cmd frames, so the frame grid, the
    threads and the OS enter the tau the TCU sees: the step ``realised tau`` is the time
    between the first frames with C2's and with C1's new command being sent (monotonic, as
    the automation's sender saw ``bus.send`` return).  Synchronisation time from C2's frame.
    """
    c, r = b.plan.overlap_upshift_timed, b.plan.overlap_upshift
    sync_limits = c.sync_time_ms or r.sync_time_ms
    dip = r.max_torque_dip_nm if c.max_torque_dip_nm is None else c.max_torque_dip_nm
    peak = r.max_torque_peak_nm if c.max_torque_peak_nm is None else c.max_torque_peak_nm
    tie_limit = r.max_tie_up_ms if c.max_tie_up_ms is None else c.max_tie_up_ms
    contact = c.tie_up_contact_bar or r.tie_up_contact_bar
    frm, to = set(b.plan.gears[c.from_gear]), set(b.plan.gears[c.to_gear])
    if len(frm - to) != 1 or len(to - frm) != 1:
        raise BenchError(f"{c.from_gear}->{c.to_gear} is not a single-swap shift")
    ((off,), (on,)) = (frm - to, to - frm)
    r_to = b.plan.ratios[c.to_gear]
    b.tcu.gear(c.from_gear, c.hold_bar)
    oil = _conditioned(b, "oil temperature before the shift")
    b.wait(1.0)
    before = b.plc.actuals().t_out_nm
    torques: list[float] = []
    tie = TieUp(b.plan.ratios[c.from_gear], contact)
    released = threading.Event()
    synced: list[float] = []  # the first synchronised sample's time
    done = threading.Event()

    def watch() -> None:  # as overlap_upshift's, and the synchronisation from the speeds
        while not done.is_set():
            try:
                a = b.plc.actuals()
            except BenchError:
                return
            t = time.monotonic()
            torques.append(a.t_out_nm)
            tie.add(t, a.w_in_rad_s, a.w_out_rad_s, a.pressures_bar[on])
            if (
                not synced
                and released.is_set()
                and abs(a.w_out_rad_s) > 1.0
                and abs(a.w_in_rad_s / a.w_out_rad_s - r_to) <= c.sync_tolerance * abs(r_to)
            ):
                synced.append(t)
            time.sleep(0.001)

    hold = dict.fromkeys(frm, c.hold_bar)
    watcher = threading.Thread(target=watch, name="strain", daemon=True)
    watcher.start()
    try:
        t0 = time.monotonic()
        g_apply = b.tcu.command(hold | {on: c.shift_bar})  # II: activate C2
        deadline = t0 + c.tau_ms / 1000.0
        while (left := deadline - time.monotonic()) > 0:  # III: sleep tau
            time.sleep(left)
        slept = time.monotonic() - t0
        g_release = b.tcu.command(hold | {on: c.shift_bar, off: 0.0})  # IV: deactivate C1
        released.set()
        t_apply, t_release = b.tcu.sent_at(g_apply), b.tcu.sent_at(g_release)
        _wait_for(lambda: bool(synced), max(0.0, t_apply + c.timeout_s - time.monotonic()))
        if synced:  # V: C2 to the hold pressure, adjust_delay_s after synchronisation
            b.wait(max(0.0, synced[0] + c.adjust_delay_s - time.monotonic()))
    finally:
        done.set()
        watcher.join(2.0)
        b.tcu.gear(c.to_gear, c.hold_bar)
    b.wait(0.5)
    tau = (t_release - t_apply) * 1e3
    sync_ms = (synced[0] - t_apply) * 1e3 if synced else None
    return [
        oil,
        Step(f"{c.from_gear}->{c.to_gear} tau {c.tau_ms} ms (automation-timed) synchronised",
             float(bool(synced)), 1.0, 1.0),
        Step("synchronisation time", sync_ms, *sync_limits, "ms"),
        Step("output torque dip", before - min(torques) if torques else None, None, dip, "N*m"),
        Step("output torque peak", max(torques) - before if torques else None, None, peak,
             "N*m"),
        Step("off-going tie-up time", tie.ms if torques else None, None, tie_limit, "ms"),
        # the tau the TCU got: between the two frames' sending, not the sleep
        Step("realised tau", tau, c.tau_ms - c.tau_tolerance_ms, c.tau_ms + c.tau_tolerance_ms,
             "ms", f"{on} frame -> {off} frame sent (monotonic); the sleep took "
             f"{slept * 1e3:.3f} ms"),
    ]  # fmt: skip


def load_reversal(b: Bench) -> list[Step]:
    """+T then -T on the input in a gear at reduced pressure: the ratio must hold."""
    c = b.plan.load_reversal
    design = b.plan.ratios[c.gear]
    lo, hi = sorted((design * (1 - c.tolerance), design * (1 + c.tolerance)))
    b.tcu.gear(c.gear, c.hold_bar)
    b.wait(c.settle_s)
    steps = []
    for sign, label in ((1.0, "drive"), (-1.0, "coast")):
        b.plc.input_torque(sign * c.torque_nm)
        b.wait(c.settle_s)
        r, _ = _ratio(b, c.sample_s)
        steps.append(Step(f"gear {c.gear} {label} {sign * c.torque_nm:+.0f} N*m ratio", r, lo, hi))
    b.plc.input_torque(b.plan.init.input_torque_nm)
    b.tcu.gear(b.plan.init.gear, b.plan.init.hold_bar)
    b.wait(c.settle_s)
    return steps


def speed_sensors(b: Bench) -> list[Step]:
    """Compare the TCU's speed signals with the bench's dyno speeds."""
    c = b.plan.speed_sensors
    b.tcu.gear(c.gear, b.plan.init.hold_bar)
    b.wait(c.settle_s)
    a = b.plc.actuals()
    tcu = {
        "input": b.tcu.signal("TCU_Speeds.W_In", c.max_age_s) / RPM,
        "output": b.tcu.signal("TCU_Speeds.W_Out", c.max_age_s) / RPM,
        "intermediate": b.tcu.signal("TCU_Speeds.W_Int", c.max_age_s) / RPM,
    }
    expect = {
        "input": a.w_in_rad_s,
        "output": a.w_out_rad_s,
        "intermediate": a.w_out_rad_s * c.w_int_per_w_out,
    }
    steps = []
    for name, want in expect.items():
        tol = abs(want) * c.tolerance + 1.0  # 1 rad/s: the 0.5 rpm resolution and sampling
        steps.append(Step(f"{name} speed sensor", tcu[name], want - tol, want + tol, "rad/s"))
    return steps


def _conditioned(b: Bench, label: str = "oil temperature") -> Step:
    """Wait until the oil is in the plan's window (the tests before may have heated it)."""
    c = b.plan.oil_check
    b.plc.oil_set_point(c.set_point_c)
    lo, hi = c.window_c
    _wait_for(lambda: lo <= b.plc.oil_c() <= hi, c.timeout_s)
    return Step(label, b.plc.oil_c(), lo, hi, "degC")


def oil_check(b: Bench) -> list[Step]:
    """Precondition: the oil conditioned to the plan's temperature before anything is judged."""
    return [_conditioned(b)]


def drag_test(b: Bench) -> list[Step]:
    """Per gear: input torque 0, output turned so the input runs at speed; the drag it takes.

    The output machine's torque carries every loss; referred to the input (-T_out / R) it is
    what a speed-controlled input machine would measure.
    """
    c = b.plan.drag_test
    steps = [_conditioned(b, "oil temperature before the drag test")]  # drag ~ viscosity
    b.plc.input_torque(0.0)
    for g, limit in c.max_input_torque_nm.items():
        ratio = b.plan.ratios[g]
        b.tcu.gear(g, b.plan.init.hold_bar)
        b.plc.output_speed(c.input_speed_rad_s / ratio)
        b.wait(c.settle_s)
        t_out = statistics.fmean(a.t_out_nm for a in b.sample(c.sample_s))
        steps.append(Step(f"gear {g} drag torque", -t_out / ratio, None, limit, "N*m"))
    b.plc.output_speed(b.plan.init.output_speed_rad_s)
    b.plc.input_torque(b.plan.init.input_torque_nm)
    b.tcu.gear(b.plan.init.gear, b.plan.init.hold_bar)
    b.wait(b.plan.init.settle_s)
    return steps


def pump_check(b: Bench) -> list[Step]:
    """Check that the mechanical pump alone holds the line pressure at a low input speed."""
    c = b.plan.pump_check
    b.tcu.gear(c.gear, b.plan.init.hold_bar)
    b.plc.input_torque(0.0)
    b.plc.output_speed(c.input_speed_rad_s / b.plan.ratios[c.gear])
    b.wait(c.settle_s)
    b.plc.set("pump_on", False)  # the electric pump: the bench's pump command
    b.wait(c.settle_s)
    line = b.plc.line_pressure_bar()
    b.plc.set("pump_on", True)
    b.plc.output_speed(b.plan.init.output_speed_rad_s)
    b.plc.input_torque(b.plan.init.input_torque_nm)
    b.tcu.gear(b.plan.init.gear, b.plan.init.hold_bar)
    b.wait(b.plan.init.settle_s)
    return [Step(f"line pressure, mechanical pump at {c.input_speed_rad_s:g} rad/s", line,
                 c.min_line_bar, None, "bar")]  # fmt: skip


def _park(client: object, request: bool, timeout_ms: int) -> tuple[int, int, int]:
    """UDS 0x0203: P or not P; return (status, engaged, ratchets during the routine)."""
    opt = bytes((int(request),)) + timeout_ms.to_bytes(2, "big")
    resp = client.start_routine(0x0203, data=opt)  # type: ignore[attr-defined]
    status, engaged, _state, ratchets, _ms, _torque = struct.unpack(
        ">BBBHHh", resp.service_data.routine_status_record
    )
    return status, engaged, ratchets


def park_lock(b: Bench) -> list[Step]:
    """Park lock in neutral, the output machine turning the output shaft.

    P at crawl speed must seat; the output machine then pushes against the lock, which must
    hold without the shaft turning; not P under that load must release; P well above the
    ratchet speed must ratchet and never seat.
    """
    c = b.plan.park_lock
    b.plc.input_torque(0.0)
    b.tcu.command({})  # neutral: every element open
    b.plc.output_speed(c.crawl_rad_s)
    b.wait(1.5)
    steps = []
    with b.tcu.uds() as client:
        _unlocked(client)
        status, engaged, _ = _park(client, True, c.timeout_ms)
        steps.append(Step(f"seats at {c.crawl_rad_s:g} rad/s", float(engaged), 1.0, 1.0))
        b.plc.output_speed(c.hold_push_rad_s)  # the speed loop winds up against the lock
        b.wait(c.hold_s)
        torque, _ = b.plc.park()
        speed = abs(b.plc.actuals().w_out_rad_s)
        steps.append(Step("holding torque", abs(torque), c.min_hold_nm, None, "N*m"))
        steps.append(Step("output speed while held", speed, None, c.max_hold_speed_rad_s,
                          "rad/s"))  # fmt: skip
        status, engaged, _ = _park(client, False, c.timeout_ms)
        released = float(status == 0 and not engaged)
        steps.append(Step(f"releases under {abs(torque):.0f} N*m", released, 1.0, 1.0))
        b.plc.output_speed(c.ratchet_rad_s)
        b.wait(1.5)
        status, engaged, ratchets = _park(client, True, c.timeout_ms)
        steps.append(Step(f"no lock at {c.ratchet_rad_s:g} rad/s", float(engaged), 0.0, 0.0))
        steps.append(Step(f"ratchets at {c.ratchet_rad_s:g} rad/s", float(ratchets), 1.0, None))
        _park(client, False, c.timeout_ms)
        client.change_session(1)  # the TCU takes the park command back
    b.plc.output_speed(b.plan.init.output_speed_rad_s)
    b.plc.input_torque(b.plan.init.input_torque_nm)
    b.tcu.gear(b.plan.init.gear, b.plan.init.hold_bar)
    b.wait(b.plan.init.settle_s + 1.0)
    return steps


def run(b: Bench, names: tuple[str, ...]) -> list[Procedure]:
    """Run the named procedures in order; a procedure that raises records the error."""
    out: list[Procedure] = []
    gear_pass: tuple[list[Step], list[Step]] | None = None
    table: dict[str, Callable[[Bench], list[Step]]] = {
        "init": init, "plateau_check": plateau_check, "overlap_upshift": overlap_upshift,
        "overlap_upshift_timed": overlap_upshift_timed, "load_reversal": load_reversal,
        "speed_sensors": speed_sensors, "oil_check": oil_check,
        "drag_test": drag_test, "pump_check": pump_check, "park_lock": park_lock,
    }  # fmt: skip
    for name in names:
        t0 = time.monotonic()
        before = b.comms.snapshot()
        proc = Procedure(name)
        try:
            if name in ("ratio_check", "pressure_check"):
                if gear_pass is None:
                    gear_pass = ratio_and_pressures(b)
                proc.steps = gear_pass[0] if name == "ratio_check" else gear_pass[1]
            else:
                proc.steps = table[name](b)
        except Exception as err:
            proc.error = f"{type(err).__name__}: {err}"
        proc.duration_s = time.monotonic() - t0
        proc.comms = {k: v - before[k] for k, v in b.comms.snapshot().items()}
        out.append(proc)
    return out
