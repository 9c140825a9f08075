"""Server cycle timing against cyclictest, in the same run and the same scheduling class.

The full server loop runs in this process (plant stepping, telemetry to a subscriber in a
second process, control socket), while Debian's ``cyclictest`` (rt-tests) runs alongside at
the same period and policy.  Both report wake-up latency = actual wake - absolute deadline.
Absolute numbers move between runs and machines (docs/timing.md); the ratio within one run is
the figure of merit: goal ``ratio_p99 <= 1.5`` and ``ratio_p999 <= 2``.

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
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

FIFO_PRIORITY = 80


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
        counts[10**9] = overflow  # beyond the histogram: counted as very late
    stats = histogram_stats(counts, max_us, period_us)
    stats["histogram_overflows"] = overflow
    return stats


def _subscriber(endpoint: str, seconds: float) -> subprocess.Popen[str]:
    code = (
        "import sys, time, zmq\n"
        "s = zmq.Context().socket(zmq.SUB); s.setsockopt(zmq.SUBSCRIBE, b'')\n"
        "s.connect(sys.argv[1])\n"
        "end = time.monotonic() + float(sys.argv[2]); n = 0\n"
        "while time.monotonic() < end:\n"
        "    if s.poll(100): s.recv_multipart(); n += 1\n"
        "print(n)\n"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code, endpoint, str(seconds)], stdout=subprocess.PIPE, text=True
    )


def run(cfg: BenchConfig, params: BenchParams, seconds: float, sched: str) -> dict[str, Any]:
    """Run server and cyclictest side by side for ``seconds``; return the comparison."""
    from bench_server.app import run_server
    from bench_server.runtime.timing_log import percentiles_us, read_log

    period_us = params.cycle_s * 1e6
    fifo = sched == "fifo"
    rt = cfg.runtime.realtime.model_copy(update={"fifo_priority": FIFO_PRIORITY if fifo else 0})
    port = _free_port()
    cfg = cfg.model_copy(
        update={
            "runtime": cfg.runtime.model_copy(update={"realtime": rt}),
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
    cyclic = shutil.which("cyclictest")
    cycles = round(seconds / params.cycle_s)
    if cyclic is None:
        notes.append("cyclictest not found (install rt-tests): comparison skipped")
    else:
        argv = [cyclic, "-q", "-i", str(round(period_us)), "-l", str(cycles), "-h", "20000"]
        if fifo:
            argv += ["-p", str(FIFO_PRIORITY), "--policy=fifo"]
        else:
            argv += ["--policy=other"]
        if cfg.runtime.realtime.mlock:
            argv.append("-m")
    procs: list[subprocess.Popen[str]] = []

    def start_cyclictest(_endpoints: dict[str, str]) -> None:
        # when the server is ready: both measure the same seconds
        procs.append(
            subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        )

    sub = _subscriber(f"tcp://127.0.0.1:{port}", seconds + 15.0)
    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "timing.bstl")
        options: dict[str, Any] = {}
        result = run_server(
            cfg, params, log, seconds, options.update,
            ready=start_cyclictest if cyclic is not None else None,
        )  # fmt: skip
        ct_proc = procs[0] if procs else None
        header, recs = read_log(log)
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
        "telemetry_sent": result.summary["telemetry_sent"],
        "telemetry_drops": result.summary["telemetry_drops"],
    }
    sub.terminate()
    out: dict[str, Any] = {
        "sched": sched,
        "seconds": seconds,
        "period_us": period_us,
        "server": server,
    }
    if fifo and not options.get("sched_fifo", {}).get("effective"):
        notes.append("SCHED_FIFO not permitted for the server: it ran under SCHED_OTHER")
    if ct_proc is not None:
        try:
            text, err = ct_proc.communicate(timeout=seconds + 30.0)
        except subprocess.TimeoutExpired:
            ct_proc.kill()
            text, err = ct_proc.communicate()
        if ct_proc.returncode != 0:
            notes.append(f"cyclictest failed ({ct_proc.returncode}): {err.strip()[:200]}")
        else:
            ct = parse_cyclictest(text, period_us)
            out["cyclictest"] = ct
            if ct["p99_us"] and woken["p99_us"] is not None:
                out["ratio_p99"] = woken["p99_us"] / max(ct["p99_us"], 1.0)
            if ct["p999_us"] and woken["p999_us"] is not None:
                out["ratio_p999"] = woken["p999_us"] / max(ct["p999_us"], 1.0)
            if ct["p99_us"] and server["p99_us"] is not None:  # every cycle, caught up too
                out["ratio_p99_all_cycles"] = server["p99_us"] / max(ct["p99_us"], 1.0)
    out["options"] = options
    out["notes"] = notes
    out["exit_code"] = result.exit_code
    out["machine"] = {
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
        "time": time.strftime("%Y-%m-%d %H:%M"),
    }
    return out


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
