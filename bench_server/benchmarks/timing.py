"""Server cycle timing against cyclictest, in the same run and the same scheduling class.

The full server loop runs in this process (plant stepping, telemetry to a subscriber in a
second process, control socket), while Debian's ``cyclictest`` (rt-tests) runs alongside at
the same period and policy.  Both report wake-up latency = actual wake - absolute deadline.
Absolute numbers move between runs and machines (docs/timing.md); the ratio within one run is
the figure of merit.  ``goals`` says which of these benchmarks a run met (never test
thresholds): ``ratio_p99 <= 1``, ``ratio_p999 <= 1.5``, ``exec_p99_us <= 150`` and no more
overruns than cyclictest's late wake-ups.

``Setup`` chooses what runs beside the cycle: ``load`` ``none`` (the telemetry subscriber) or
``full`` (:mod:`bench_server.benchmarks.load`: Modbus, OPC UA and UDS clients as well, from
the moment the server is ready to the end), and ``runtime.processes``.  ``--alone`` is
:mod:`bench_server.benchmarks.timing_alone`.

Like with like: after a stall cyclictest skips the periods it missed, while the server runs
them back to back to catch up (``runtime.max_catch_up``).  The ratios therefore compare the
server's *timer wake-ups* (``server.timer_wakes``: every cycle but those run back to back
after an overrun) with cyclictest's; ``server`` itself covers every cycle, and
``server.caught_up`` counts the others.

cyclictest holds ``/dev/cpu_dma_latency`` at 0 while it runs, for the whole machine, and so
does the server by default.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.benchmarks import load

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

FIFO_PRIORITY = 80
#: the bucket of cyclictest's histogram overflows (past ``-h 20000``: counted as very late)
OVERFLOW_US = 10**9
#: goals (benchmarks, never test thresholds): in one run under load, and the server alone
GOALS_UNDER_LOAD = {"ratio_p99": 1.0, "ratio_p999": 1.5, "exec_p99_us": 150.0}
GOALS_ALONE = {"ratio_p99": 1.5, "exec_p99_us": 150.0}


@dataclass(frozen=True)
class Setup:
    """What runs beside the cycle: the client load and the process layout."""

    load: str = "none"  #: ``none`` (the telemetry subscriber) or ``full`` (:mod:`.load`)
    processes: str = "split"  #: ``runtime.processes``: ``split`` or ``single``


def histogram_stats(
    counts: dict[int, int], max_us: float | None, period_us: float
) -> dict[str, Any]:
    """p50/p99/p99.9/max and the count above one period from a 1-us histogram."""
    total = sum(counts.values())
    if total == 0:
        return {
            "p50_us": None,
            "p99_us": None,
            "p999_us": None,
            "max_us": max_us,
            "overruns": 0,
            "cycles": 0,
        }
    keys = sorted(counts)
    cum = np.cumsum([counts[k] for k in keys])

    def pct(p: float) -> float:
        return float(keys[int(np.searchsorted(cum, p / 100.0 * total))])

    return {
        "p50_us": pct(50.0),
        "p99_us": pct(99.0),
        "p999_us": pct(99.9),
        "max_us": max_us,
        "overruns": int(sum(c for k, c in counts.items() if k > period_us)),
        "cycles": int(total),
    }


def parse_cyclictest(text: str, period_us: float) -> dict[str, Any]:
    """Parse ``cyclictest -q -h N`` output (histogram lines ``bucket count``)."""
    counts: dict[int, int] = {}
    max_us: float | None = None
    overflow = 0
    for line in text.splitlines():
        if line.startswith("# Max Latencies:"):
            max_us = float(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows:"):
            overflow = int(line.split(":")[1].split()[0])
        elif line and line[0].isdigit():
            bucket, count = line.split()[:2]
            if int(count):
                counts[int(bucket)] = int(count)
    if overflow:
        counts[OVERFLOW_US] = overflow  # beyond the histogram: counted as very late
    stats = histogram_stats(counts, max_us, period_us)
    stats["histogram_overflows"] = overflow
    return stats


def run(
    cfg: BenchConfig, params: BenchParams, seconds: float, sched: str, how: Setup = Setup()
) -> dict[str, Any]:
    """Run server and cyclictest side by side for ``seconds``; return the comparison.

    :param how: the client load and the process layout (:class:`Setup`).
    """
    from bench_server.app import run_server
    from bench_server.runtime.timing_log import read_log

    period_us = params.cycle_s * 1e6
    fifo = sched == "fifo"
    rt = cfg.runtime.realtime.model_copy(update={"fifo_priority": FIFO_PRIORITY if fifo else 0})
    port = _free_port()
    runtime = cfg.runtime.model_copy(update={"realtime": rt, "processes": how.processes})
    cfg = cfg.model_copy(
        update={
            "runtime": runtime,
            "telemetry": cfg.telemetry.model_copy(
                update={"enabled": True, "endpoint": f"tcp://127.0.0.1:{port}"}
            ),
            "control": cfg.control.model_copy(update={"endpoint": "tcp://127.0.0.1:*"}),
            # the fieldbus servers run (idle) as in the default server, on free ports
            "modbus": cfg.modbus.model_copy(update={"port": 0}),
            "opcua": cfg.opcua.model_copy(update={"endpoint": "opc.tcp://127.0.0.1:0"}),
            "socketcand": cfg.socketcand.model_copy(update={"port": 0}),
        }
    )
    notes: list[str] = []
    argv = cyclictest_argv(period_us, seconds, sched, cfg.runtime.realtime.mlock, notes)
    procs: list[subprocess.Popen[str]] = []
    generators = load.prepare(how.load)  # they import while the server starts

    def start_clients(endpoints: dict[str, str]) -> None:
        # when the server is ready, before its first cycle: both measure the same seconds,
        # under the load
        load.warm(generators)
        if argv is not None:
            procs.append(
                subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            )
        load.go(generators, endpoints, time.monotonic() + seconds)

    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "timing.bstl")
        options: dict[str, Any] = {}
        try:
            result = run_server(cfg, params, log, seconds, options.update, ready=start_clients)
        except BaseException:
            for proc in [*procs, *generators.values()]:
                proc.kill()
            raise
        ct_proc = procs[0] if procs else None
        header, recs = read_log(log)
    clients = load.collect(generators)
    server, woken = server_stats(header, recs)
    server["telemetry_sent"] = result.summary["telemetry_sent"]
    server["telemetry_drops"] = result.summary["telemetry_drops"]
    out: dict[str, Any] = {
        "sched": sched,
        "processes": how.processes,
        "load": {"level": how.load, **clients},
        "seconds": seconds,
        "period_us": period_us,
        "server": server,
    }
    if fifo and not options.get("sched_fifo", {}).get("effective"):
        notes.append("SCHED_FIFO not permitted for the server: it ran under SCHED_OTHER")
    if ct_proc is not None:
        compare(out, woken, finish_cyclictest(ct_proc, seconds, period_us, notes), notes)
    out["goals"] = goals(out, alone=False)
    out["options"] = options
    out["notes"] = notes
    out["exit_code"] = result.exit_code
    out["machine"] = machine()
    return out


def server_stats(header: Any, recs: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Return the server's figures from its timing log, and those of its timer wake-ups."""
    from bench_server.runtime.timing_log import percentiles_us

    lat = percentiles_us(recs["latency_ns"])
    # a cycle that ran back to back after an overrun (catch-up) was not woken by the timer;
    # cyclictest skips missed periods instead, so the ratios compare the timer's wake-ups only
    caught_up = caught_up_mask(recs["overrun"], recs["skipped"])
    woken = percentiles_us(recs["latency_ns"][~caught_up])
    server = {
        "p50_us": lat["p50_us"],
        "p99_us": lat["p99_us"],
        "p999_us": lat["p999_us"],
        "max_us": lat["max_us"],
        "overruns": int(np.count_nonzero(recs["overrun"])),
        "late_over_period": int(np.count_nonzero(recs["latency_ns"] > header.period_ns)),
        "skipped": int(recs["skipped"].sum()),
        "caught_up": int(np.count_nonzero(caught_up)),
        "timer_wakes": {k: woken[k] for k in ("p50_us", "p99_us", "p999_us", "max_us")},
        "cycles": int(recs.size),
        "exec_p99_us": percentiles_us(recs["exec_ns"])["p99_us"],
    }
    return server, woken


def cyclictest_argv(
    period_us: float, seconds: float, sched: str, mlock: bool, notes: list[str]
) -> list[str] | None:
    """Return cyclictest's command line for ``seconds`` at the period, None without it."""
    cyclic = shutil.which("cyclictest")
    if cyclic is None:
        notes.append("cyclictest not found (install rt-tests): comparison skipped")
        return None
    cycles = round(seconds / (period_us / 1e6))
    argv = [cyclic, "-q", "-i", str(round(period_us)), "-l", str(cycles), "-h", "20000"]
    if sched == "fifo":
        argv += ["-p", str(FIFO_PRIORITY), "--policy=fifo"]
    else:
        argv += ["--policy=other"]
    if mlock:
        argv.append("-m")
    return argv


def finish_cyclictest(
    proc: subprocess.Popen[str], seconds: float, period_us: float, notes: list[str]
) -> dict[str, Any] | None:
    """Wait for cyclictest; return its figures (None when it failed, said in ``notes``)."""
    try:
        text, err = proc.communicate(timeout=seconds + 30.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        text, err = proc.communicate()
    if proc.returncode != 0:
        notes.append(f"cyclictest failed ({proc.returncode}): {err.strip()[:200]}")
        return None
    return parse_cyclictest(text, period_us)


def compare(
    out: dict[str, Any], woken: dict[str, Any], ct: dict[str, Any] | None, notes: list[str]
) -> None:
    """Put cyclictest's figures, the ratios and the late cycles side by side into ``out``."""
    server = out["server"]
    if ct is None:
        return
    out["cyclictest"] = ct

    def known(v: float | None) -> bool:  # past the histogram's end: no number to divide by
        return bool(v) and v is not None and v < OVERFLOW_US

    if known(ct["p99_us"]) and woken["p99_us"] is not None:
        out["ratio_p99"] = woken["p99_us"] / max(ct["p99_us"], 1.0)
    if known(ct["p999_us"]) and woken["p999_us"] is not None:
        out["ratio_p999"] = woken["p999_us"] / max(ct["p999_us"], 1.0)
    if known(ct["p99_us"]) and server["p99_us"] is not None:  # every cycle, caught up too
        out["ratio_p99_all_cycles"] = server["p99_us"] / max(ct["p99_us"], 1.0)
    if not (known(ct["p99_us"]) and known(ct["p999_us"])):
        notes.append("a cyclictest percentile is past its 20 ms histogram: that ratio is left out")
    out["late_cycles"] = {
        "server_overruns": server["overruns"],
        "server_late_over_period": server["late_over_period"],
        "cyclictest_overruns": ct["overruns"],
    }


def goals(out: dict[str, Any], alone: bool) -> dict[str, bool | None]:
    """Return which goals the run met (None: not measured, e.g. without cyclictest)."""
    limits = GOALS_ALONE if alone else GOALS_UNDER_LOAD
    res: dict[str, bool | None] = {}
    for key, limit in limits.items():
        v = out["server"].get(key) if key == "exec_p99_us" else out.get(key)
        res[f"{key} <= {limit:g}"] = None if v is None else bool(v <= limit)
    late = out.get("late_cycles")
    res["overruns <= cyclictest late"] = (
        None if late is None else bool(late["server_overruns"] <= late["cyclictest_overruns"])
    )
    return res


def machine() -> dict[str, Any]:
    """CPUs, Python, time of the run."""
    return {
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
        "time": time.strftime("%Y-%m-%d %H:%M"),
    }


def caught_up_mask(overrun: NDArray[np.bool_], skipped: NDArray[Any]) -> NDArray[np.bool_]:
    """Mark the cycles that ran back to back to catch up, not woken by the timer.

    Cycle ``i`` caught up when cycle ``i - 1`` overran into later deadlines and no cycle was
    skipped after it (when cycles are skipped, the next one waits for its own deadline).
    """
    out = np.zeros(overrun.size, dtype=bool)
    out[1:] = overrun[:-1] & (skipped[:-1] == 0)
    return out


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
