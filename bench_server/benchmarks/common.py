"""Helpers the benchmarks share: ports, control requests, a server, CPU time, percentiles."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import zmq

from bench_server.core.errors import BenchError


def free_port() -> int:
    """Return a TCP port that is free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def control(endpoint: str, cmd: dict[str, Any], timeout_s: float = 10.0) -> dict[str, Any]:
    """Send one request to the server's ZeroMQ control endpoint; return the reply object."""
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context.instance()
    req = ctx.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.setsockopt(zmq.RCVTIMEO, round(timeout_s * 1000))
    req.connect(endpoint)
    try:
        req.send_json(cmd)
        rep = req.recv_json()
    finally:
        req.close(0)
    if not isinstance(rep, dict):
        raise BenchError(f"control reply is not an object: {rep!r}")
    return rep


def spawn_server(*args: str, until: str = "ready") -> subprocess.Popen[str]:
    """Start ``bench-server run ARGS`` and return once its stderr has printed ``until``."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    for _ in range(200):
        if until in proc.stderr.readline():
            break
    return proc


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct_ms(values_s: list[float]) -> dict[str, float | int | None]:
    """n, p50, p99, p99.9 and max of durations in seconds, in ms (None: no values)."""
    if not values_s:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "p999_ms": None, "max_ms": None}
    v = np.asarray(values_s) * 1e3
    q = np.percentile(v, [50.0, 99.0, 99.9])
    return {"n": int(v.size), "p50_ms": float(q[0]), "p99_ms": float(q[1]),
            "p999_ms": float(q[2]), "max_ms": float(v.max())}  # fmt: skip


def cycle_phase(recs: Any, first: int, last: int) -> dict[str, Any]:
    """Cycles, overruns, execution and wake latency of the timing log's cycles [first, last)."""
    sel = recs[(recs["index"] >= first) & (recs["index"] < last)]
    ex = sel["exec_ns"].astype(np.float64) / 1e3
    lat = sel["latency_ns"].astype(np.float64) / 1e3
    return {
        "cycles": int(sel.size),
        "overruns": int(sel["overrun"].sum()),
        "exec_p50_us": float(np.percentile(ex, 50)) if ex.size else None,
        "exec_p99_us": float(np.percentile(ex, 99)) if ex.size else None,
        "wake_latency_p99_us": float(np.percentile(lat, 99)) if lat.size else None,
    }
