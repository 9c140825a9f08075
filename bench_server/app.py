"""Composition root: a station, its endpoints and the cycle, from configuration.

Nothing here computes anything of the bench.  :func:`run_server` builds the
:class:`~bench_server.station.Station` (parts from :mod:`bench_server.config.station`), opens
the configured endpoints (:mod:`bench_server.io.endpoint`) under a
:class:`~bench_server.io.supervisor.Supervisor`, and only then starts the cycle's clock,
so that the first cycle is on time.  Per cycle: every endpoint drains into the station, the
station steps, every endpoint emits.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.config.station import build_matrix, station_parts
from bench_server.core.errors import ConfigError, EndpointError
from bench_server.io import endpoint
from bench_server.io.supervisor import Supervisor
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs
from bench_server.runtime import realtime
from bench_server.runtime.clock import MonotonicClock
from bench_server.runtime.cycle import CycleRunner, drive
from bench_server.runtime.schedule import Schedule
from bench_server.runtime.timerfd import open_timer
from bench_server.runtime.timing_log import Rotation, TimingLog
from bench_server.station import Station

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams
    from bench_server.processes.bridge import CycleBridge


@dataclass(frozen=True)
class RunResult:
    """Outcome of :func:`run_server`."""

    exit_code: int
    summary: dict[str, Any]
    options: dict[str, Any]
    error: str | None = None


class Run:
    """The runtime's view of one run: the cycle, the status reply, the stop hook.

    Tests step it by hand (:meth:`cycle`) with endpoints that were never opened.
    """

    def __init__(
        self, station: Station, sup: Supervisor, bridge: CycleBridge | None = None
    ) -> None:
        self.station = station
        self.sup = sup
        self.bridge = bridge
        self.runner: CycleRunner | None = None
        self.t_start_ns = 0
        self._stop_early = False
        self._k = 0

    def stop(self) -> None:
        """Stop after the current cycle (before the first: do not start)."""
        if self.runner is not None:
            self.runner.stop()
        else:
            self._stop_early = True

    def cycle(self, k: int) -> None:
        """Endpoints drain in, the station steps, endpoints emit."""
        self._k = k
        bridge = self.bridge
        if bridge is None:
            self.sup.drain(self.station)
            self.station.cycle(k)
            self.sup.emit(self.station, k)
            return
        bridge.work(k, self.station.cycle, self.status, self.timing())
        if bridge.stop_requested:
            self.stop()
        if bridge.failure is not None:
            raise EndpointError(bridge.failure)

    def due(self) -> float | None:
        """Return the next deadline as wall-clock seconds (what arrived by then is this cycle's)."""
        r = self.runner
        if r is None:
            return None
        # the wall clock may be stepped (NTP, a resumed VM): convert at the time of asking
        left_ns = r.schedule.deadline(self._k + 1) - r.clock.now_ns()
        return time.time() + left_ns / 1e9

    def timing(self) -> Any:
        """Return the timing record of the cycle that just ran."""
        return self.runner.last if self.runner is not None else None

    def status(self) -> dict[str, Any]:
        """Return the ``status`` reply: runtime counters, the station, every endpoint."""
        st = self.station.status()
        r = self.runner
        sched = r.schedule if r is not None else None
        now = time.monotonic_ns()
        out: dict[str, Any] = {
            "state": st.pop("state"),
            "cycle": sched.index if sched else 0,
            "executed_cycles": r.executed if r else 0,
            "sim_time_s": st.pop("sim_time_s"),
            "wall_time_s": (now - self.t_start_ns) / 1e9 if self.t_start_ns else 0.0,
            "overruns": sched.overruns_total if sched else 0,
            "skipped": sched.skipped_total if sched else 0,
            "telemetry_sent": 0,
            "telemetry_drops": 0,
            **st,
            "can": None,
        }
        out["plc"]["fieldbus"] = {}
        out["processes"] = {"mode": "single"} if self.bridge is None else self.bridge.status()
        mx = self.station.matrix
        if self.bridge is not None and mx is not None:  # the endpoint process puts it in "can"
            out["processes"]["matrix"] = vars(mx.counters).copy()
        self.sup.status_into(out)
        return out


def _options(applied: realtime.AppliedRealtime, timer_ok: bool, timer_why: str) -> dict[str, Any]:
    """Return the start-up report's real-time part: what took effect."""
    return {
        **applied.as_dict(),
        "timer": {
            "effective": timer_ok,
            "detail": timer_why
            if timer_ok
            else f"{timer_why}; falling back to loop.call_later (ms-grained)",
        },
        "event_loop": {  # "uvloop" or "asyncio", not the module of the loop class
            "effective": True,
            "detail": type(asyncio.get_running_loop()).__module__.split(".")[0],
        },
    }


async def _serve(
    config_path: str | None,
    cfg: BenchConfig,
    params: BenchParams,
    plant: Any,
    timing_log: str | None,
    duration_s: float,
    hooks: tuple[Callable[[dict[str, Any]], None], Callable[[dict[str, str]], None]],
) -> RunResult:
    report, ready = hooks
    _check_writable(timing_log)
    matrix = build_matrix(cfg, params, config_path) if cfg.can.enabled else None
    station = Station(station_parts(cfg, params, plant, config_path, matrix, image=True))
    bridge = None
    rt = cfg.runtime.realtime
    if cfg.runtime.processes == "split":  # before the real-time options: not inherited
        from bench_server.processes.bridge import CycleBridge

        kept = rt.cpus or (own_cpu() if rt.own_cpu else ())  # the endpoints keep off these
        bridge = CycleBridge(station, cfg, config_path, timing_log, kept)
        try:
            bridge.start()
        except BaseException:
            bridge.close()
            raise
    applied = realtime.apply(
        realtime.RealtimeOptions(
            fifo_priority=rt.fifo_priority,
            cpus=rt.cpus,
            mlock=rt.mlock,
            timer_slack_ns=rt.timer_slack_ns,
            cpu_dma_latency=rt.cpu_dma_latency,
            spin_margin_ns=round(rt.spin_margin_s * 1e9),
        )
    )
    timer, timer_why = open_timer()
    options = _options(applied, timer is not None, timer_why)
    loop = asyncio.get_running_loop()
    error: str | None = None
    log: TimingLog | None = None
    sup = Supervisor(grace_s=2.0)
    run = Run(station, sup, bridge)
    for sig in (signal.SIGINT, signal.SIGTERM):  # until every endpoint is closed again
        loop.add_signal_handler(sig, run.stop)
    try:
        async with sup:
            ctx = endpoint.EndpointContext(
                cfg, station, config_path, run.stop, run.status, run.timing, run.due
            )
            ctx.timing_log = timing_log  # the event log goes beside it
            for kind in endpoint.enabled(cfg, timing_log) if bridge is None else ():
                ep = endpoint.make(kind, ctx)
                await sup.start(ep)
                ctx.opened[kind] = ep
                options[kind] = {"effective": True, "detail": ep.describe()}
            if bridge is not None:
                options.update(bridge.options)
            options["processes"] = {"effective": True, "detail": _processes(bridge)}
            report(options)
            ready(sup.describe() if bridge is None else bridge.endpoints)
            # every endpoint is up: only now the clock starts, so the first cycle is on time
            clock = MonotonicClock()
            period = round(params.cycle_s * 1e9)
            t0 = clock.now_ns() + 2 * period
            schedule = Schedule(
                period,
                t0 - t0 % period,
                round(cfg.runtime.phase_s * 1e9) % period,
                cfg.runtime.max_catch_up,
            )
            rc = cfg.runtime
            log = TimingLog(
                timing_log, period, schedule.t0_ns,
                time.time_ns() + (schedule.t0_ns - clock.now_ns()),
                rotation=Rotation(rc.timing_log_max_bytes, rc.timing_log_max_s, rc.timing_log_keep),
            )  # fmt: skip
            run.runner = CycleRunner(
                schedule, run.cycle, clock, log, applied.spin_margin_ns,
                max_cycles=round(duration_s / params.cycle_s) if duration_s > 0 else None,
            )  # fmt: skip
            if run._stop_early:
                run.runner.stop()
            if bridge is not None:
                bridge.started(schedule.deadline(0), period)
            run.t_start_ns = clock.now_ns()
            try:
                await drive(run.runner, timer, clock)
            except Exception as err:  # the plant or the cycle failed: stop, flush, report
                error = f"cycle {schedule.index}: {type(err).__name__}: {err}"
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        if timer is not None:
            timer.close()
        if log is not None:
            log.close()
        applied.close()
        if bridge is not None:
            bridge.close()
    assert log is not None
    final = None if bridge is None else bridge.final or {}
    return _result(sup, log, timing_log, options, error, final)


def own_cpu() -> tuple[int, ...]:
    """Return the CPU kept for the cycle: the last this process may use (none with one)."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return ()
    return (allowed[-1],) if len(allowed) >= 2 else ()


def _processes(bridge: CycleBridge | None) -> str:
    """One line of the start-up report: where the cycle and the endpoints run."""
    if bridge is None:
        return "single: the cycle and the endpoints on one event loop (runtime.processes)"
    pid = bridge.proc.pid if bridge.proc is not None else "?"
    cpus = ",".join(map(str, bridge.cycle_cpus))
    off = f" off CPU {cpus}" if cpus else ""
    if cpus and not bridge.cfg.runtime.realtime.cpus:
        off += " (kept for the cycle; --no-own-cpu: anywhere)"
    return (
        f"split: the cycle in this process, the endpoints in process {pid}{off} "
        '(runtime.processes = "single" runs them on one loop)'
    )


def _check_writable(path: str | None) -> None:
    """Refuse a timing log that cannot be written before any endpoint opens a port."""
    if path is None:
        return
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise ConfigError(
            "configuration", "runtime.timing_log", f"cannot write {path}: {err.strerror}"
        ) from err


def _result(
    sup: Supervisor,
    log: TimingLog,
    timing_log: str | None,
    options: dict[str, Any],
    error: Any,
    final: dict[str, Any] | None = None,
) -> RunResult:
    """Return the run's summary from the timing log and the endpoints' final counters.

    :param final: the endpoint process' last counters (the split mode; None: ``sup``'s).
    """
    summ = log.summary()
    telemetry = sup.get("telemetry")
    counts = telemetry.status() if telemetry is not None else None
    if final is not None:
        counts = {k: final[k] for k in ("telemetry_sent", "telemetry_drops") if k in final}
    summ.update({"telemetry_sent": 0, "telemetry_drops": 0, **(counts or {})})
    summ["timing_log"] = timing_log
    summ["log_buffers_added"] = log.extra_buffers
    record = sup.get("record")
    st = record.status() if record is not None else None
    if final is not None:
        st = final.get("record")
    if st is not None:
        summ["record"] = st
        if st["error"] is not None:
            error = error or f"recording: {st['error']}"
    if log.error is not None:
        error = error or f"timing log: {log.error}"
    return RunResult(1 if error else 0, summ, options, error)


def run_server(
    cfg: BenchConfig,
    params: BenchParams,
    timing_log: str | None,
    duration_s: float,
    report: Callable[[dict[str, Any]], None] | None = None,
    plant: Any = None,
    config_path: str | None = None,
    ready: Callable[[dict[str, str]], None] | None = None,
) -> RunResult:
    """Run the server until stopped (signal, control ``stop``, duration) or a failure.

    :param report: called once with the start-up options report (what took effect).
    :param plant: a plant object; default: the compiled bench plant.
    :param ready: called once when every endpoint is up, with what each serves, just before
        the first cycle.
    """
    want = cfg.runtime.realtime.event_loop
    loop_factory = None
    if want == "uvloop":
        try:
            import uvloop

            loop_factory = uvloop.new_event_loop
        except ImportError:  # pragma: no cover - uvloop is a pinned dependency
            print("bench-server: uvloop not installed; using the asyncio loop", file=sys.stderr)
    if plant is None:
        plant = FastBench(params)
        # load (or compile) the kernel now, not in the first timed cycle
        FastBench(params).step(PlantInputs((0.0,) * len(params.elements)))
    hooks = (report or (lambda _o: None), ready or (lambda _e: None))
    with asyncio.Runner(loop_factory=loop_factory) as runner:
        result = runner.run(_serve(config_path, cfg, params, plant, timing_log, duration_s, hooks))
    if timing_log is None:
        return result
    summ = {**result.summary, "error": result.error}
    try:
        Path(f"{timing_log}.summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    except OSError as err:
        return replace(result, exit_code=1, error=result.error or f"cannot write summary: {err}")
    return result
