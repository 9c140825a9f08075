"""The split mode: the image snapshot is never torn, full queues are counted, a killed endpoint
process is started again while the cycle runs on, and the cycle process' end stops the bench."""

from __future__ import annotations

import json
import multiprocessing
import os
import pickle
import signal
import socket
import subprocess
import sys
import time
from typing import TYPE_CHECKING

import numpy as np
import pytest
import zmq

from bench_server.runtime.seqlock import Seqlock
from bench_server.runtime.timing_log import read_log

if TYPE_CHECKING:
    from pathlib import Path

SIZE = 64
N = 30_000


def _writer(fd: int, n: int) -> None:
    """Write ``n`` snapshots at 10 kHz (ten times the cycle's rate), each all ``k``."""
    block = Seqlock(SIZE, fd)
    row = np.empty(SIZE)
    nxt = time.perf_counter()
    for k in range(1, n + 1):
        row.fill(float(k))
        block.write(k, row)
        nxt += 1e-4
        while time.perf_counter() < nxt:
            pass
    block.close()


def test_a_reader_gets_one_write_whole_while_another_process_writes() -> None:
    block = Seqlock(SIZE)
    # forked: the child has the block's file descriptor (the endpoint process gets it passed)
    proc = multiprocessing.get_context("fork").Process(target=_writer, args=(block.fd, N))
    proc.start()
    seen: set[int] = set()
    try:
        while proc.is_alive() or not seen:
            k, v = block.read()
            assert np.all(v == v[0]), f"torn snapshot: {np.unique(v)}"
            assert k == 0 or v[0] == float(k), "the index is not the values' cycle"
            seen.add(k)
    finally:
        proc.join(30)
        k, v = block.read()
        block.close()
    assert k == N
    assert np.all(v == float(N))
    assert len(seen) > 10, "the reader never ran while the writer wrote"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bridge(tmp_path: Path) -> object:
    from bench_server.config.loader import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.config.station import station_parts
    from bench_server.plant.kernel import FastBench
    from bench_server.processes.bridge import CycleBridge
    from bench_server.station import Station

    cfg = load_config(None)
    params = load_bench_params(cfg, None)
    station = Station(station_parts(cfg, params, FastBench(params), None, None, image=True))
    return CycleBridge(station, cfg, None, str(tmp_path / "t.bstl"))


def test_a_full_queue_to_the_endpoints_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    bridge = _bridge(tmp_path)
    bridge._ready = True  # type: ignore[attr-defined]  # an endpoint process that stopped reading
    peer = bridge.peer  # type: ignore[attr-defined]
    try:
        st = bridge.station  # type: ignore[attr-defined]
        n = 12_000  # some 8 MB of messages: twice the queue
        for k in range(n):
            bridge.work(k, st.cycle, lambda: {})  # type: ignore[attr-defined]
        c = bridge.counters  # type: ignore[attr-defined]
        assert c.dropped > 0
        assert c.sent + c.dropped >= n  # one "out" a cycle, plus "tx" when frames are due
        assert bridge.block.written == n  # type: ignore[attr-defined]  # the cycle ran on
        got = 0
        while True:
            try:
                msg = pickle.loads(peer.recv(1 << 20))
            except BlockingIOError:
                break
            assert msg[0] in ("tx", "out")
            got += 1
        assert got == c.sent
    finally:
        bridge.close()  # type: ignore[attr-defined]


def _control(port: int, req: dict[str, object], timeout_ms: int = 3000) -> dict[str, object]:
    ctx = zmq.Context()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(f"tcp://127.0.0.1:{port}")
    try:
        s.send_json(req)
        if not s.poll(timeout_ms):
            raise TimeoutError
        out: dict[str, object] = s.recv_json()  # type: ignore[assignment]
        return out
    finally:
        s.close(0)
        ctx.term()


def _status(port: int, deadline_s: float) -> dict[str, object]:
    end = time.monotonic() + deadline_s
    while True:  # a (re)starting endpoint process answers once every endpoint is open
        try:
            rep = _control(port, {"cmd": "status"})
            if rep["ok"]:
                return rep["result"]  # type: ignore[return-value]
        except TimeoutError:
            pass
        if time.monotonic() > end:
            raise TimeoutError(f"no status within {deadline_s} s")
        time.sleep(0.2)


def _start(tmp_path: Path, duration: float, *extra: str) -> tuple[subprocess.Popen[str], int]:
    port = _free_port()
    args = [
        sys.executable, "-m", "bench_server", "run", "--duration", str(duration),
        "--control", f"tcp://127.0.0.1:{port}", "--telemetry", "tcp://127.0.0.1:*",
        "--modbus-port", "0", "--opcua-endpoint", "opc.tcp://127.0.0.1:0",
        "--socketcand-port", "0", "--timing-log", str(tmp_path / "t.bstl"), *extra,
    ]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    for _ in range(200):
        if "ready:" in proc.stderr.readline():
            break
    return proc, port


def test_a_killed_endpoint_process_is_started_again_and_the_cycle_runs_on(
    tmp_path: Path,
) -> None:
    proc, port = _start(tmp_path, 12.0)
    try:
        st = _status(port, 10.0)
        procs = st["processes"]
        assert procs["mode"] == "split"  # type: ignore[index]
        pid = procs["endpoint_pid"]  # type: ignore[index]
        assert pid != proc.pid
        allowed = sorted(os.sched_getaffinity(0))
        if len(allowed) >= 2:  # the last CPU kept free for the cycle
            assert allowed[-1] not in os.sched_getaffinity(pid)  # type: ignore[arg-type]
        before = st["executed_cycles"]
        os.kill(pid, signal.SIGKILL)  # type: ignore[arg-type]
        time.sleep(1.0)
        st = _status(port, 60.0)  # the new endpoint process answers on the same address
        procs = st["processes"]
        assert procs["restarts"] == 1  # type: ignore[index]
        assert procs["exits"] == ["signal 9"]  # type: ignore[index]
        assert procs["endpoint_pid"] != pid  # type: ignore[index]
        assert st["executed_cycles"] > before  # type: ignore[operator]
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "starting it again (restart 1); the cycle runs on" in err
    _, recs = read_log(tmp_path / "t.bstl")
    assert recs.size == 12_000  # every cycle ran, the endpoint process' death in between
    assert np.all(np.diff(recs["index"].astype(np.int64)) >= 1)
    assert (tmp_path / "t.bstl.restart1.events.jsonl").exists()


def test_the_cycle_process_killed_ends_the_endpoint_process_with_its_files_complete(
    tmp_path: Path,
) -> None:
    rec = tmp_path / "rec"
    proc, port = _start(tmp_path, 0.0, "--record", str(rec))
    try:
        st = _status(port, 10.0)
        pid = st["processes"]["endpoint_pid"]  # type: ignore[index]
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                os.kill(pid, 0)  # type: ignore[arg-type]
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail("the endpoint process outlived the cycle process")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    from asammdf import MDF

    with MDF(rec / "plant.mf4") as mdf:
        t = mdf.get("w_in_rad_s").timestamps
    assert t.size > 500  # a second of cycles or more, written out when it ended
    events = (rec / "events.jsonl").read_text().splitlines()
    assert json.loads(events[0])["kind"] == "header"
