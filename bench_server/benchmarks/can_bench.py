"""CAN benchmark: UDS latency, cyclic TX jitter, sustainable frame rate, cycle overruns.

Two transports, each against the full server (plant, TCU, UDS, matrix, telemetry off):

* ``virtual``: python-can's in-process virtual bus; the server runs in this process, on one
  loop (``runtime.processes = "single"``: the bus must be the tester's), and the tester in a
  thread (both share one interpreter: the figures include GIL contention);
* ``socketcand``: the server runs as ``bench-server run`` in a subprocess (its default split
  mode: the cycle in one process, the endpoints in another) and the tester connects with
  python-can's ``socketcand`` client over loopback TCP; ``socketcand_single`` the same with the
  server on one loop (``--processes single``), for comparison in the same run.

UDS latency is request frame sent -> first response frame received, for TesterPresent
(single frame) and ReadDataByIdentifier F190 (first frame of a multi-frame response).
TX jitter is the spacing of ``TCU_Speeds`` (10 ms) minus 10 ms, from the frames' bus
timestamps (set when the server sends on the virtual bus; when the socketcand bridge reads
them for ``socketcand``), and separately as the tester's ``recv`` sees them.
The flood sends unknown-id frames at increasing rates for ``flood_s`` each and
compares with the server's receive counters.
"""

from __future__ import annotations

import itertools
import json
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import free_port, spawn_server

RATES = (1000, 5000, 10000, 20000)


def _pct(values_s: list[float]) -> dict[str, float | int | None]:
    if not values_s:
        return {"p50_us": None, "p99_us": None, "max_us": None, "n": 0}
    v = np.asarray(values_s) * 1e6
    return {
        "p50_us": float(np.percentile(v, 50)),
        "p99_us": float(np.percentile(v, 99)),
        "max_us": float(v.max()),
        "n": int(v.size),
    }


def _request(bus: can.BusABC, data: bytes, timeout: float = 0.5) -> float | None:
    msg = can.Message(arbitration_id=0x7E1, data=data.ljust(8, b"\x00"), is_extended_id=False)
    t0 = time.perf_counter()
    bus.send(msg)
    end = t0 + timeout
    while (left := end - time.perf_counter()) > 0:
        r = bus.recv(left)
        if r is not None and r.arbitration_id == 0x7E9:
            t = time.perf_counter() - t0
            if r.data[0] >> 4 == 1:  # first frame: abort the transfer politely
                bus.send(
                    can.Message(
                        arbitration_id=0x7E1,
                        data=b"\x32\x00\x00".ljust(8, b"\x00"),
                        is_extended_id=False,
                    )
                )
            return t
    return None


def tester(bus: can.BusABC, control: str, n_requests: int, flood_s: float) -> dict[str, Any]:
    """Run the measurements on an open tester bus; stop the server at the end."""
    out: dict[str, Any] = {}
    # cyclic TX jitter
    stamps: list[float] = []
    bus_stamps: list[float] = []
    alive: list[int] = []
    end = time.perf_counter() + 2.0
    while time.perf_counter() < end:
        r = bus.recv(0.05)
        if r is not None and r.arbitration_id == 0x181:
            stamps.append(time.perf_counter())
            bus_stamps.append(r.timestamp)
            alive.append(r.data[6] >> 4)  # TCU_Speeds.Alive, bits 52..55
    out["tx_frames"] = len(alive)
    # a frame lost or sent twice shows as a step of the 4-bit alive counter other than +1
    out["tx_alive_gaps"] = sum((b - a) % 16 != 1 for a, b in itertools.pairwise(alive))
    d = np.diff(bus_stamps)
    out["tx_period_mean_ms"] = float(d.mean() * 1e3) if d.size else None
    out["tx_jitter"] = _pct(list(np.abs(d - 0.010))) if d.size else _pct([])
    dr = np.diff(stamps)
    out["tx_jitter_at_tester_recv"] = _pct(list(np.abs(dr - 0.010))) if dr.size else _pct([])
    # UDS latency
    sf = [t for _ in range(n_requests) if (t := _request(bus, b"\x02\x3e\x00")) is not None]
    mf = [
        t for _ in range(n_requests // 2) if (t := _request(bus, b"\x03\x22\xf1\x90")) is not None
    ]
    out["uds_tester_present"] = _pct(sf)
    out["uds_vin_first_frame"] = _pct(mf)
    out["uds_lost"] = n_requests + n_requests // 2 - len(sf) - len(mf)
    # flood
    flood = []
    for rate in RATES:
        before = request(control, {"cmd": "status"})["result"]["can"]
        t0 = time.perf_counter()
        n = int(rate * flood_s)
        for i in range(n):
            bus.send(
                can.Message(arbitration_id=0x123, data=i.to_bytes(4, "big"), is_extended_id=False)
            )
            if i % 50 == 49:
                time.sleep(max(0.0, t0 + (i + 1) / rate - time.perf_counter()))
        achieved = n / (time.perf_counter() - t0)
        time.sleep(0.3)
        after = request(control, {"cmd": "status"})["result"]["can"]
        got = after["unknown_frames"] - before["unknown_frames"]
        overflow = after["rx_overflow"] - before["rx_overflow"]
        flood.append(
            {"rate_fps": rate, "achieved_fps": achieved, "sent": n, "handled": got,
             "lost": n - got, "rx_overflow": overflow}
        )  # fmt: skip
    out["flood"] = flood
    ok = [f["rate_fps"] for f in flood if f["lost"] == 0]
    out["sustained_fps_without_loss"] = max(ok) if ok else 0
    status = request(control, {"cmd": "status"})["result"]
    out["server_overruns"] = status["overruns"]
    out["server_cycles"] = status["executed_cycles"]
    request(control, {"cmd": "stop"})
    return out


def run_virtual(n_requests: int, flood_s: float) -> dict[str, Any]:
    """Server in this process, tester in a thread, python-can virtual bus."""
    from bench_server.app import run_server
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params

    channel = f"bench-{uuid.uuid4().hex}"
    control = f"tcp://127.0.0.1:{free_port()}"
    over = {
        "can.channel": (channel, "bench"),
        # the tester's virtual bus is in this process: so must the server's endpoints be
        "runtime.processes": ("single", "bench"),
        "control.endpoint": (control, "bench"),
        "telemetry.enabled": (False, "bench"),
        "socketcand.enabled": (False, "bench"),
        "modbus.port": (0, "bench"),
        "opcua.enabled": (False, "bench"),
    }
    cfg = load_config(None, over)
    params = load_bench_params(cfg)
    result: dict[str, Any] = {}

    def go() -> None:
        time.sleep(1.5)
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            result.update(tester(bus, control, n_requests, flood_s))
        except Exception as err:
            result["error"] = f"{type(err).__name__}: {err}"
            request(control, {"cmd": "stop"})
        finally:
            bus.shutdown()

    t = threading.Thread(target=go)
    t.start()
    run = run_server(cfg, params, None, 600.0)
    t.join(60)
    result["late_over_period"] = run.summary["late_over_1_period"]
    result["latency_p99_us"] = run.summary["latency"]["p99_us"]
    return result


def run_socketcand(n_requests: int, flood_s: float, processes: str = "split") -> dict[str, Any]:
    """Server in a subprocess, tester over python-can's socketcand client.

    :param processes: the server's ``runtime.processes``.
    """
    port, ctl = free_port(), free_port()
    control = f"tcp://127.0.0.1:{ctl}"
    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "t.bstl")
        proc = spawn_server(
            "--timing-log", log, "--socketcand-port", str(port), "--control", control,
            "--telemetry", "tcp://127.0.0.1:*", "--modbus-port", "0", "--no-opcua",
            "--processes", processes, until="socketcand",
        )  # fmt: skip
        bus = can.Bus(
            interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True
        )
        try:
            result = tester(bus, control, n_requests, flood_s)
        finally:
            bus.shutdown()
        proc.wait(30)
        summary = json.loads(Path(f"{log}.summary.json").read_text())
    result["late_over_period"] = summary["late_over_1_period"]
    result["latency_p99_us"] = summary["latency"]["p99_us"]
    return result


def run(n_requests: int = 500, flood_s: float = 1.0) -> dict[str, Any]:
    """Both transports; a JSON-able dict."""
    return {
        "virtual": run_virtual(n_requests, flood_s),
        "socketcand": run_socketcand(n_requests, flood_s),
        "socketcand_single": run_socketcand(n_requests, flood_s, "single"),
        "goals": {"uds_p99_us": 2000, "tx_jitter_p99_us": 200},
    }
