"""Helpers the benchmarks share: a free loopback port, one control request."""

from __future__ import annotations

import socket
import subprocess
import sys
from typing import Any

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
