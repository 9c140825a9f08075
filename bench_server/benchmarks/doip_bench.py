"""DoIP benchmark: UDS latency over DoIP next to the CAN transport's, against one server.

The server runs as ``bench-server run`` in a subprocess (``runtime.processes`` as asked); in
the same run and interleaved request by request (so both see the same machine), a tester
measures

* over DoIP (a raw TCP_DATA socket, TCP_NODELAY, routing-activated, this package's codec):
  diagnostic message sent -> its ACK (0x8002), and -> the UDS response (0x8001) complete;
* over DoIP with doipclient 1.2.2 and udsoncan's connector, if installed (what a tester
  using that library sees: it waits for the ACK, then reads the response);
* over CAN through the socketcand bridge: request frame sent -> first response frame (as
  ``bench can``), and -> the whole response through ISO-TP (can-isotp, flow control).

Requests: TesterPresent (3E 00, a single frame on CAN) and ReadDataByIdentifier F190 (the
VIN, 20 bytes: a multi-frame response on CAN, one message on DoIP).
"""

from __future__ import annotations

import json
import random
import socket
import struct
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import can

from bench_server.benchmarks.can_bench import _pct
from bench_server.benchmarks.can_bench import _request as can_first_frame
from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import free_port, spawn_server
from bench_server.core.errors import BenchError
from bench_server.io import doip

TCU, TESTER = 0x07E1, 0x0E00
REQUESTS = {"tester_present": b"\x3e\x00", "vin": b"\x22\xf1\x90"}


class RawTester:
    """One routing-activated TCP_DATA socket, blocking (the measuring side)."""

    def __init__(self, port: int) -> None:
        """Connect and activate routing as ``TESTER``."""
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        body = struct.pack("!HBL", TESTER, 0, 0)
        self.sock.sendall(doip.message(2, doip.ROUTING_ACTIVATION_REQUEST, body))
        ptype, payload = self.read()
        if ptype != doip.ROUTING_ACTIVATION_RESPONSE or payload[4] != doip.RA_SUCCESS:
            raise BenchError(f"routing activation refused: {ptype:04X} {payload.hex()}")

    def read(self) -> tuple[int, bytes]:
        """Return the next message (payload type, payload)."""
        while True:
            if len(self.buf) >= 8:
                _, _, ptype, n = doip.HEADER.unpack_from(self.buf)
                if len(self.buf) >= 8 + n:
                    payload, self.buf = self.buf[8 : 8 + n], self.buf[8 + n :]
                    return ptype, payload
            chunk = self.sock.recv(65536)
            if not chunk:
                raise BenchError("the DoIP entity closed the socket")
            self.buf += chunk

    def request(self, data: bytes) -> tuple[float, float]:
        """Send one UDS request; return (s to the ACK, s to the response)."""
        t0 = time.perf_counter()
        self.sock.sendall(
            doip.message(2, doip.DIAGNOSTIC_MESSAGE, doip.diagnostic(TESTER, TCU, data))
        )
        ack = None
        while True:
            ptype, _ = self.read()
            if ptype == doip.DIAGNOSTIC_ACK:
                ack = time.perf_counter() - t0
            elif ptype == doip.DIAGNOSTIC_MESSAGE and ack is not None:
                return ack, time.perf_counter() - t0

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


def _doipclient(port: int) -> Any:
    try:
        from doipclient.client import DoIPClient
        from doipclient.connectors import DoIPClientUDSConnector
    except ImportError:  # a development dependency (requirements-dev.lock)
        return None
    client = DoIPClient("127.0.0.1", TCU, tcp_port=port, client_logical_address=0x0E01)  # type: ignore[no-untyped-call]
    conn = DoIPClientUDSConnector(client, close_connection=True)  # type: ignore[no-untyped-call]
    conn.open()  # type: ignore[no-untyped-call]
    return conn


def _round_trip(conn: Any, data: bytes) -> float | None:
    """Send one request on a udsoncan connection; return s to its response (None: lost)."""
    t0 = time.perf_counter()
    conn.send(data)
    got = conn.wait_frame(timeout=2.0)
    return time.perf_counter() - t0 if got is not None else None


def measure(doip_port: int, can_port: int, n: int) -> dict[str, Any]:
    """Interleave the transports request by request; return their latency figures."""
    import isotp
    from udsoncan.connections import PythonIsoTpConnection

    raw = RawTester(doip_port)
    lib = _doipclient(doip_port)
    sniff = can.Bus(interface="socketcand", host="127.0.0.1", port=can_port, channel="vcan0",
                    tcp_tune=True)  # fmt: skip
    iso_bus = can.Bus(interface="socketcand", host="127.0.0.1", port=can_port, channel="vcan0",
                      tcp_tune=True)  # fmt: skip
    notifier = can.Notifier(iso_bus, [])
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9)
    stack = isotp.NotifierBasedCanStack(iso_bus, notifier, address=address,
                                        params={"blocking_send": True, "stmin": 0})  # fmt: skip
    iso = PythonIsoTpConnection(stack)
    iso.open()
    time.sleep(0.3)  # socketcand forwards frames a moment after raw mode
    out: dict[str, Any] = {}
    rng = random.Random(0)
    try:
        for name, data in REQUESTS.items():
            acks, resps, libs, firsts, wholes = [], [], [], [], []
            first = b"\x02\x3e\x00" if name == "tester_present" else b"\x03\x22\xf1\x90"
            for i in range(n + 20):  # the first 20 of each: warm-up, not counted
                # a random pause before each request: no transport keeps one cycle phase
                time.sleep(rng.uniform(0.0, 0.001))
                a, r = raw.request(data)
                lt = None
                if lib is not None:
                    time.sleep(rng.uniform(0.0, 0.001))
                    lt = _round_trip(lib, data)
                time.sleep(rng.uniform(0.0, 0.001))
                iso.empty_rxqueue()  # (it also hears the answers to the first-frame requests)
                wt = _round_trip(iso, data)
                while sniff.recv(0) is not None:  # what it heard of the ISO-TP exchange
                    pass
                time.sleep(rng.uniform(0.0, 0.001))
                ff = can_first_frame(sniff, first)
                if i >= 20:
                    acks.append(a)
                    resps.append(r)
                    libs += [lt] if lt is not None else []
                    firsts += [ff] if ff is not None else []
                    wholes += [wt] if wt is not None else []
            out[name] = {
                "doip_ack": _pct(acks), "doip_response": _pct(resps),
                "doip_doipclient": _pct(libs) if lib is not None else None,
                "can_first_frame": _pct(firsts), "can_isotp_response": _pct(wholes),
            }  # fmt: skip
    finally:
        raw.close()
        if lib is not None:
            lib.close()
        iso.close()
        notifier.stop()
        iso_bus.shutdown()
        sniff.shutdown()
    return out


def run(n_requests: int = 500, processes: str = "split") -> dict[str, Any]:
    """One server, every transport measured; a JSON-able dict."""
    can_port, doip_port, ctl = free_port(), free_port(), free_port()
    control = f"tcp://127.0.0.1:{ctl}"
    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "t.bstl")
        cfg = Path(tmp) / "bench.toml"
        cfg.write_text("[doip]\nudp_port = 0\n")  # (TCP from the option below)
        proc = spawn_server(
            "--config", str(cfg), "--timing-log", log, "--socketcand-port", str(can_port),
            "--doip-port", str(doip_port), "--control", control, "--telemetry", "tcp://127.0.0.1:*",
            "--modbus-port", "0", "--no-opcua", "--processes", processes, until="ready",
        )  # fmt: skip
        for pipe in (proc.stdout, proc.stderr):  # read on: a full pipe would stall the server
            threading.Thread(target=lambda f=pipe: f and f.read(), daemon=True).start()
        try:
            result: dict[str, Any] = {"processes": processes, "requests": n_requests}
            result |= measure(doip_port, can_port, n_requests)
            status = request(control, {"cmd": "status"})["result"]
            result["server_overruns"] = status["overruns"]
            result["server_cycles"] = status["executed_cycles"]
            result["doip_status"] = status.get("doip")
        finally:
            request(control, {"cmd": "stop"})
            proc.wait(30)
        summary = json.loads(Path(f"{log}.summary.json").read_text())
    result["late_over_period"] = summary["late_over_1_period"]
    result["cycle_latency_p99_us"] = summary["latency"]["p99_us"]
    return result
