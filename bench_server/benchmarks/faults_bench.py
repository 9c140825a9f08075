"""Communication-fault benchmark: each impairment set on a running server, measured by a client.

One ``bench-server run`` in a subprocess (the default bench, fault layer on); the clients are
pymodbus (Modbus/TCP) and python-can's ``socketcand`` interface (CAN, UDS over raw ISO-TP
single frames) in this process.  Every impairment is injected over the control socket
(``comm_fault``) and cleared again (``comm_clear``), between unimpaired phases of the same
length, so that each measurement has its own reference from the same run:

* ``modbus.delay``: the answers (``to_client``) delayed by 5 ms +- 2 ms uniform; p50 of the
  request latency (reads polled at 100 Hz) against the unimpaired p50;
* ``modbus.loss``: 5 % of the requests (``to_bench``) lost; the share of requests that time out
  (50 ms) over ``--requests`` requests (>= 2000);
* ``can.drop``: 10 % of the 10 ms ``TCU_Speeds`` frames dropped; the share the tester counts
  from the gaps of their 4-bit alive counter;
* ``can.delay``: ``TCU_Speeds`` delayed by 3 ms; each frame's arrival relative to its due
  time, median, against the same in the unimpaired phases.  Arrival is the bus time stamp
  the tester receives with the frame (socketcand sends it, as a CAN interface stamps frames
  in hardware); the due time is the arrival of ``TCU_Pressures_A``, sent in the same cycles.
  The tester's own ``recv`` times would also show when the server's event loop got round to
  forwarding: after a cycle's work, which is longer in the cycles that send the 10 ms frames;
* ``uds.delay``: UDS responses delayed by 20 ms; p50 of TesterPresent's response time against
  the unimpaired p50;
* ``overruns``: the cycle's overruns during the impaired and the unimpaired phases (from the
  ``status`` reply before and after each phase), with the phases' total length.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import free_port, spawn_server

SPEEDS_ID = 0x181  # TCU_Speeds, 10 ms, alive counter in bits 52..55
REF_ID = 0x182  # TCU_Pressures_A, 10 ms, sent in the same cycles: the frames' due time


class _Phases:
    """Overruns counted per phase kind from the server's ``status``."""

    def __init__(self, control: str) -> None:
        self.control = control
        self.overruns = {"unimpaired": 0, "impaired": 0}
        self.seconds = {"unimpaired": 0.0, "impaired": 0.0}

    def status(self) -> dict[str, Any]:
        rep = request(self.control, {"cmd": "status"})
        return dict(rep["result"])

    def run(self, kind: str, fault: dict[str, Any] | None, body: Any) -> Any:
        """Run ``body()`` with ``fault`` active (None: unimpaired); count overruns."""
        if fault is not None:
            rep = request(self.control, {"cmd": "comm_fault", "fault": fault})
            if not rep["ok"]:
                raise RuntimeError(f"comm_fault refused: {rep['error']}")
        before = self.status()["overruns"]
        t0 = time.perf_counter()
        try:
            return body()
        finally:
            self.seconds[kind] += time.perf_counter() - t0
            self.overruns[kind] += self.status()["overruns"] - before
            if fault is not None:
                request(self.control, {"cmd": "comm_clear", "name": "*"})


def _modbus_latencies(client: Any, n: int, period_s: float = 0.010) -> list[float]:
    """Request latencies of ``n`` reads polled every ``period_s``, as an automation samples.

    Back-to-back requests would lock to the cycle: each would follow an answer released by
    the cycle and wait for the rest of its work, which is the event loop's, not the fault's.
    """
    out = []
    t0 = time.perf_counter()
    for i in range(n):
        time.sleep(max(0.0, t0 + i * period_s - time.perf_counter()))
        t = time.perf_counter()
        r = client.read_holding_registers(0, count=4)
        if not r.isError():
            out.append(time.perf_counter() - t)
    return out


def _modbus_timeouts(client: Any, n: int) -> int:
    lost = 0
    for _ in range(n):
        try:
            r = client.read_holding_registers(0, count=4)
            lost += r.isError()
        except Exception:  # pymodbus raises ModbusIOException on a timeout
            lost += 1
    return lost


def _speeds(bus: can.BusABC, seconds: float) -> tuple[list[int], list[float]]:
    """Return TCU_Speeds' alive counters for ``seconds`` and their arrivals after due (ms).

    The due time is the arrival of TCU_Pressures_A, sent in the same cycles.
    """
    while bus.recv(0.0) is not None:  # what queued before this phase
        pass
    alive: list[int] = []
    arrivals: list[tuple[int, float]] = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        r = bus.recv(0.05)
        if r is not None and r.arbitration_id in (SPEEDS_ID, REF_ID):
            arrivals.append((r.arbitration_id, r.timestamp))  # bus time (socketcand)
            if r.arbitration_id == SPEEDS_ID:
                alive.append(r.data[6] >> 4)
    return alive, _relative(arrivals)


def _relative(arrivals: list[tuple[int, float]]) -> list[float]:
    """Return each TCU_Speeds arrival minus the last TCU_Pressures_A arrival before it (ms).

    Folded into +-5 ms (one period), so a frame delayed past its cycle's reference counts.
    """
    out = []
    ref: float | None = None
    for fid, t in arrivals:
        if fid == REF_ID:
            ref = t
        elif ref is not None:
            d = ((t - ref) * 1e3 + 5.0) % 10.0 - 5.0
            out.append(d)
    return out


def _lost_share(alive: list[int]) -> float:
    """Frames lost / frames sent, from the alive counter's steps."""
    lost = sum((b - a - 1) % 16 for a, b in itertools.pairwise(alive))
    return lost / (lost + len(alive)) if alive else math.nan


def _uds(bus: can.BusABC, n: int) -> list[float]:
    out = []
    for _ in range(n):
        msg = can.Message(arbitration_id=0x7E1, data=b"\x02\x3e\x00".ljust(8, b"\x00"),
                          is_extended_id=False)  # fmt: skip
        t0 = time.perf_counter()
        bus.send(msg)
        end = t0 + 0.5
        while (left := end - time.perf_counter()) > 0:
            r = bus.recv(left)
            if r is not None and r.arbitration_id == 0x7E9:
                out.append(time.perf_counter() - t0)
                break
        time.sleep(0.005)
    return out


def _p50_ms(v: list[float]) -> float:
    return float(np.median(v) * 1e3) if v else math.nan


def run(requests: int = 2000, can_s: float = 8.0, uds_requests: int = 100) -> dict[str, Any]:
    """Run the server and every phase; return the JSON-able result."""
    from pymodbus.client import ModbusTcpClient

    mb, sc, ctl = free_port(), free_port(), free_port()
    control = f"tcp://127.0.0.1:{ctl}"
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "t.bstl")
        proc = spawn_server(
            "--timing-log", log, "--socketcand-port", str(sc), "--control", control,
            "--modbus-port", str(mb), "--telemetry", "tcp://127.0.0.1:*", "--no-opcua",
        )  # fmt: skip
        ph = _Phases(control)
        client = ModbusTcpClient("127.0.0.1", port=mb, timeout=0.05, retries=0)
        try:
            client.connect()  # type: ignore[no-untyped-call]
            n_lat = max(200, requests // 4)
            base = ph.run("unimpaired", None, lambda: _modbus_latencies(client, n_lat))
            delay = {"endpoint": "modbus", "kind": "delay", "direction": "to_client",
                     "delay_ms": 5.0, "jitter": "uniform", "jitter_ms": 2.0}  # fmt: skip
            slow = ph.run("impaired", delay, lambda: _modbus_latencies(client, n_lat))
            out["modbus.delay"] = {
                "set_ms": 5.0, "jitter_ms": 2.0, "jitter": "uniform",
                "unimpaired_p50_ms": _p50_ms(base), "impaired_p50_ms": _p50_ms(slow),
                "measured_shift_p50_ms": _p50_ms(slow) - _p50_ms(base), "n": len(slow),
            }  # fmt: skip
            loss = {"endpoint": "modbus", "kind": "loss", "direction": "to_bench",
                    "probability": 0.05}  # fmt: skip
            lost = ph.run("impaired", loss, lambda: _modbus_timeouts(client, requests))
            out["modbus.loss"] = {"set": 0.05, "measured": lost / requests, "n": requests}
        finally:
            client.close()  # type: ignore[no-untyped-call]
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=sc, channel="vcan0",
                      tcp_tune=True)  # fmt: skip
        try:
            alive0, stamps0 = ph.run("unimpaired", None, lambda: _speeds(bus, can_s))
            drop = {"endpoint": "can", "kind": "drop", "frame_ids": [SPEEDS_ID],
                    "probability": 0.1}  # fmt: skip
            alive1, _ = ph.run("impaired", drop, lambda: _speeds(bus, can_s))
            out["can.drop"] = {
                "set": 0.1, "measured": _lost_share(alive1),
                "unimpaired": _lost_share(alive0), "frames": len(alive1),
            }  # fmt: skip
            cdelay = {"endpoint": "can", "kind": "delay", "frame_ids": [SPEEDS_ID],
                      "delay_ms": 3.0}  # fmt: skip
            _, stamps1 = ph.run("impaired", cdelay, lambda: _speeds(bus, can_s / 2))
            _, stamps2 = ph.run("unimpaired", None, lambda: _speeds(bus, can_s / 2))
            p0 = float(np.median(stamps0 + stamps2))
            p1 = float(np.median(stamps1))
            out["can.delay"] = {
                "set_ms": 3.0, "unimpaired_after_due_ms": p0, "impaired_after_due_ms": p1,
                "measured_shift_ms": p1 - p0, "frames": len(stamps1),
            }  # fmt: skip
            u0 = ph.run("unimpaired", None, lambda: _uds(bus, uds_requests))
            udelay = {"endpoint": "uds", "kind": "delay", "delay_ms": 20.0}
            u1 = ph.run("impaired", udelay, lambda: _uds(bus, uds_requests))
            out["uds.delay"] = {
                "set_ms": 20.0, "unimpaired_p50_ms": _p50_ms(u0), "impaired_p50_ms": _p50_ms(u1),
                "measured_shift_p50_ms": _p50_ms(u1) - _p50_ms(u0), "n": len(u1),
            }  # fmt: skip
        finally:
            bus.shutdown()
        out["overruns"] = {
            "unimpaired": ph.overruns["unimpaired"], "impaired": ph.overruns["impaired"],
            "unimpaired_s": round(ph.seconds["unimpaired"], 1),
            "impaired_s": round(ph.seconds["impaired"], 1),
            "unimpaired_per_s": ph.overruns["unimpaired"] / max(ph.seconds["unimpaired"], 1e-9),
            "impaired_per_s": ph.overruns["impaired"] / max(ph.seconds["impaired"], 1e-9),
        }  # fmt: skip
        request(control, {"cmd": "stop"})
        proc.wait(30)
    return out
