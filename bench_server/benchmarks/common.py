"""Helpers the benchmarks share: ports, control requests, a server, CPU time, percentiles."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import subprocess
import sys
import time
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


def free_ports(n: int) -> list[int]:
    """Return ``n`` distinct TCP ports free on 127.0.0.1 (all held until each is chosen)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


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


async def _paced_client(
    port: int, rate_hz: float, t_start: float, n: int, exchange: Any, setup: Any,
    out: dict[str, Any],
) -> None:  # fmt: skip
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    period = 1.0 / rate_hz
    try:
        if setup is not None:
            await setup(reader, writer)
        for k in range(n):
            due = t_start + k * period
            now = time.perf_counter()
            if due > now:
                await asyncio.sleep(due - now)
            t0 = time.perf_counter()
            if t0 - due > period:
                out["late_sends"] += 1
            ok = await exchange(reader, writer, k)
            out["latency_s"].append(time.perf_counter() - t0)
            out["bad_responses"] += not ok
    except (OSError, asyncio.IncompleteReadError) as err:
        out["errors"].append(f"{type(err).__name__}: {err}")
    finally:
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()


async def paced_load(
    port: int, clients: int, rate_hz: float, seconds: float, exchange: Any, setup: Any = None
) -> dict[str, Any]:
    """``clients`` connections to ``port``, each making ``exchange`` at ``rate_hz`` for ``seconds``.

    Paced on absolute deadlines and spread over the period, as independent pollers would be;
    each request timed from before its write to after its answer.  A request whose send
    slipped more than a period is counted late (the client itself fell behind).

    :param exchange: ``async (reader, writer, k) -> bool``: send request ``k``, read its
        answer, say whether it was right.
    :param setup: ``async (reader, writer)`` once per connection before the first request.
    :return: ``latency_s`` (every request), ``late_sends``, ``bad_responses``, ``errors``.
    """
    out: dict[str, Any] = {"latency_s": [], "late_sends": 0, "bad_responses": 0, "errors": []}
    t_start = time.perf_counter() + 0.2
    n = round(seconds * rate_hz)
    await asyncio.gather(
        *(
            _paced_client(port, rate_hz, t_start + i / (clients * rate_hz), n, exchange, setup, out)
            for i in range(clients)
        )
    )
    return out
