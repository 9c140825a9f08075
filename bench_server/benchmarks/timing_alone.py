"""``bench timing --alone``: ``bench-server run`` alone on the machine, then cyclictest alone.

The server runs as a subprocess with its defaults (all endpoints on free loopback ports, no
client connected) for ``seconds``; right after it, cyclictest runs for the same seconds in
the same scheduling class.  Both hold ``/dev/cpu_dma_latency`` at 0 while they run (the
server by default).  The figures come from the server's timing log, compared as in
:func:`bench_server.benchmarks.timing.run`; the goal is ``ratio_p99 <= 1.5``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench_server.benchmarks import timing


def run(seconds: float, sched: str, processes: str) -> dict[str, Any]:
    """Run the server alone, then cyclictest alone; return the comparison."""
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.runtime.timing_log import read_log

    cfg = load_config(None)
    period_us = load_bench_params(cfg).cycle_s * 1e6
    notes: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "bench.toml").write_text(f'[runtime]\nprocesses = "{processes}"\n')
        log = str(d / "timing.bstl")
        argv = [
            sys.executable, "-m", "bench_server", "run", "--config", str(d / "bench.toml"),
            "--duration", str(seconds), "--timing-log", log,
            "--telemetry", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*",
            "--modbus-port", "0", "--opcua-endpoint", "opc.tcp://127.0.0.1:0",
            "--socketcand-port", "0",
        ]  # fmt: skip
        if sched == "fifo":
            argv += ["--fifo", str(timing.FIFO_PRIORITY)]
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=seconds + 120.0)
        if proc.returncode != 0:
            notes.append(f"bench-server run failed ({proc.returncode}): {proc.stderr[-300:]}")
        if sched == "fifo" and not _in_effect(proc.stderr, "sched_fifo"):
            notes.append("SCHED_FIFO not permitted for the server: it ran under SCHED_OTHER")
        header, recs = read_log(log)
        summary = json.loads(Path(f"{log}.summary.json").read_text())
    server, woken = timing.server_stats(header, recs)
    server["telemetry_sent"] = summary["telemetry_sent"]
    server["telemetry_drops"] = summary["telemetry_drops"]
    out: dict[str, Any] = {
        "mode": "alone",
        "sched": sched,
        "processes": processes,
        "seconds": seconds,
        "period_us": period_us,
        "server": server,
    }
    ct_argv = timing.cyclictest_argv(period_us, seconds, sched, cfg.runtime.realtime.mlock, notes)
    if ct_argv is not None:  # right after the server, alone as well
        ct_proc = subprocess.Popen(
            ct_argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        ct = timing.finish_cyclictest(ct_proc, seconds, period_us, notes)
        timing.compare(out, woken, ct, notes)
    out["goals"] = timing.goals(out, alone=True)
    out["notes"] = notes
    out["exit_code"] = proc.returncode
    out["machine"] = timing.machine()
    return out


def _in_effect(stderr: str, option: str) -> bool:
    """Whether the start-up report (``bench-server:   NAME yes ...``) says ``option`` took."""
    for line in stderr.splitlines():
        words = line.split()
        if words[1:3] == [option, "yes"]:
            return True
    return False
