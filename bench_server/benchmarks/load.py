"""Client load for ``bench timing --load``: each kind of client in its own process.

A generator is ``python -m bench_server.benchmarks.load KIND``: it imports what it needs,
then waits for one line on stdin, its spec (JSON: where to connect, how many clients, how
fast, and ``until``, a ``time.monotonic()`` deadline: the clock is the machine's, shared by
every process).  So :func:`prepare` starts them with the server, :func:`warm` waits for
their imports when it is ready (before its first cycle) and :func:`go` hands them the
endpoints: no import storm in the measured cycles.  A generator
runs until the deadline or SIGTERM and prints one JSON object: ``clients``, ``rate_hz``,
``requests`` (answered), ``errors`` (the first one's reason and time after the start),
latency p50/p99 in ms and ``active_s`` (first to last request).  The kinds:

* ``modbus``: ``clients`` pymodbus TCP clients, each reading 10 input registers (FC04,
  address 0) at ``rate_hz``, paced on absolute deadlines, spread over the period;
* ``opcua``: one asyncua client with one subscription to every variable under
  ``Objects/PLC`` (publishing interval ``1 / rate_hz``; ``notifications`` counts what it
  delivered) and a Read of all of them at ``rate_hz`` (a bench at rest changes few values:
  the reads are the requests timed);
* ``uds``: a python-can socketcand client at ``rate_hz``: TesterPresent (3E 00) and
  ReadDataByIdentifier F190 (VIN, 20 bytes: first frame, our flow control, consecutive
  frames), each timed from the request to its last frame;
* ``telemetry``: a ZeroMQ SUB of the telemetry stream; a request is a message received.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np

#: what ``full`` adds to the telemetry subscriber: kind -> (clients, rate in Hz)
FULL = {"modbus": (10, 100.0), "opcua": (1, 50.0), "uds": (1, 50.0)}
REQ_ID, RESP_ID = 0x7E1, 0x7E9
VIN_DID = 0xF190
#: the generators stop this long before the server, so none sees its endpoints close
MARGIN_S = 0.2


class Tally:
    """Requests, errors and latencies of one generator."""

    def __init__(self, clients: int, rate_hz: float | None) -> None:
        """Start empty."""
        self.clients, self.rate_hz = clients, rate_hz
        self.latency_s: list[float] = []
        self.requests = self.errors = 0
        self.extra: dict[str, Any] = {}
        self.first_error: str | None = None
        self.first_error_at_s: float | None = None
        self.t0 = time.monotonic()
        self.t_first: float | None = None
        self.t_last: float | None = None

    def ok(self, latency_s: float | None) -> None:
        """Count one answered request (``latency_s`` None: not timed)."""
        self.t_last = time.monotonic()
        if self.t_first is None:
            self.t_first = self.t_last
        if latency_s is not None:
            self.latency_s.append(latency_s)
        self.requests += 1

    def error(self, what: str) -> None:
        """Count one failed request; keep the first reason."""
        self.errors += 1
        if self.first_error is None:
            self.first_error, self.first_error_at_s = what, time.monotonic() - self.t0

    def result(self) -> dict[str, Any]:
        """Return the JSON-able figures."""
        lat = np.asarray(self.latency_s) * 1e3
        p50, p99 = (float(v) for v in np.percentile(lat, [50, 99])) if lat.size else (None, None)
        active = (self.t_last - self.t_first) if self.t_first and self.t_last else 0.0
        return {
            "clients": self.clients,
            "rate_hz": self.rate_hz,
            "requests": self.requests,
            "errors": self.errors,
            "latency_p50_ms": p50,
            "latency_p99_ms": p99,
            "active_s": active,
            "first_error": self.first_error,
            "first_error_at_s": self.first_error_at_s,
            **self.extra,
        }


async def _paced(period_s: float, offset_s: float, until: float, stop: asyncio.Event) -> Any:
    """Yield on absolute deadlines ``t0 + offset + k * period`` (late ones are not made up)."""
    due = time.monotonic() + offset_s
    while not stop.is_set() and due < until:
        now = time.monotonic()
        if due > now:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), due - now)
            if stop.is_set():
                return
        yield
        due += period_s
        if time.monotonic() > due + period_s:  # fell behind: skip, like cyclictest
            due = time.monotonic()


async def _modbus(spec: dict[str, Any], stop: asyncio.Event, tally: Tally) -> None:
    from pymodbus.client import AsyncModbusTcpClient

    async def one(i: int) -> None:
        client = AsyncModbusTcpClient("127.0.0.1", port=spec["port"], timeout=1.0, retries=0)
        if not await client.connect():
            tally.error("connect failed")
            return
        offset = i / (spec["clients"] * spec["rate_hz"])
        try:
            async for _ in _paced(1.0 / spec["rate_hz"], offset, spec["until"], stop):
                t0 = time.perf_counter()
                try:
                    rr = await client.read_input_registers(0, count=10, device_id=spec["unit"])
                except Exception as err:  # the client reports a timeout or a lost link
                    tally.error(f"{type(err).__name__}: {err}")
                    continue
                if rr.isError() or len(rr.registers) != 10:
                    tally.error(f"bad response {rr}")
                else:
                    tally.ok(time.perf_counter() - t0)
        finally:
            client.close()

    await asyncio.gather(*(one(i) for i in range(spec["clients"])))


async def _opcua(spec: dict[str, Any], stop: asyncio.Event, tally: Tally) -> None:
    from asyncua.client.client import Client

    notified: list[int] = [0]

    class Handler:
        def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
            notified[0] += 1

        def status_change_notification(self, status: Any) -> None:
            tally.error(f"status change {status}")

    client = Client(spec["url"], timeout=5.0)
    async with client:
        ns = await client.get_namespace_index(spec["namespace"])
        folder = await client.nodes.objects.get_child([f"{ns}:PLC"])
        nodes = await folder.get_children()
        sub = await client.create_subscription(1000.0 / spec["rate_hz"], Handler())
        await sub.subscribe_data_change(nodes)
        # a bench at rest changes few values: read them all as well, at the same rate
        async for _ in _paced(1.0 / spec["rate_hz"], 0.0, spec["until"], stop):
            t0 = time.perf_counter()
            try:
                await client.read_values(nodes)
            except Exception as err:  # a timeout or a bad status of the read
                tally.error(f"{type(err).__name__}: {err}")
                continue
            tally.ok(time.perf_counter() - t0)
    tally.extra.update(nodes=len(nodes), notifications=notified[0])


def _uds_transaction(bus: Any, request: bytes, timeout_s: float = 0.5) -> bytes:
    """Send one single-frame request; return the whole response (ISO-TP, our flow control)."""
    import can

    def send(data: bytes) -> None:
        msg = can.Message(arbitration_id=REQ_ID, data=data.ljust(8, b"\x00"), is_extended_id=False)
        bus.send(msg)

    send(bytes((len(request),)) + request)
    end = time.perf_counter() + timeout_s
    want, got = 0, bytearray()
    while (left := end - time.perf_counter()) > 0:
        r = bus.recv(left)
        if r is None or r.arbitration_id != RESP_ID:
            continue
        pci = r.data[0] >> 4
        if pci == 0:  # single frame
            return bytes(r.data[1 : 1 + (r.data[0] & 0xF)])
        if pci == 1:  # first frame: clear to send, no block limit, no gap
            want = (r.data[0] & 0xF) << 8 | r.data[1]
            got = bytearray(r.data[2:8])
            send(b"\x30\x00\x00")
        elif pci == 2 and want:
            got += r.data[1:8]
            if len(got) >= want:
                return bytes(got[:want])
    raise TimeoutError(f"no complete answer to {request.hex()}")


def _uds(spec: dict[str, Any], stop: asyncio.Event, tally: Tally) -> None:
    import can

    bus = can.Bus(
        interface="socketcand", host="127.0.0.1", port=spec["port"], channel=spec["channel"],
        tcp_tune=True,
    )  # fmt: skip
    read_did: list[float] = []
    try:
        # the link is up once the bridge forwards the TCU's cyclic frames: a request sent
        # before that is lost
        end = time.monotonic() + 5.0
        while bus.recv(0.1) is None and time.monotonic() < end:
            pass
        period, due = 1.0 / spec["rate_hz"], time.monotonic()
        while not stop.is_set() and due < spec["until"]:
            time.sleep(max(0.0, due - time.monotonic()))
            due = max(due + period, time.monotonic() - period)
            for req, pos in ((b"\x3e\x00", b"\x7e\x00"), (b"\x22\xf1\x90", b"\x62\xf1\x90")):
                t0 = time.perf_counter()
                try:
                    resp = _uds_transaction(bus, req)
                except TimeoutError as err:
                    tally.error(str(err))
                    continue
                dt = time.perf_counter() - t0
                if not resp.startswith(pos) or (req[0] == 0x22 and len(resp) != 20):
                    tally.error(f"answer {resp.hex()} to {req.hex()}")
                    continue
                tally.ok(dt)
                if req[0] == 0x22:
                    read_did.append(dt)
    finally:
        bus.shutdown()
    p99 = float(np.percentile(read_did, 99) * 1e3) if read_did else None
    tally.extra["read_did_p99_ms"] = p99


async def _telemetry(spec: dict[str, Any], stop: asyncio.Event, tally: Tally) -> None:
    import zmq
    import zmq.asyncio

    sock = zmq.asyncio.Context().socket(zmq.SUB)
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    sock.connect(spec["endpoint"])
    try:
        while not stop.is_set() and time.monotonic() < spec["until"]:
            if await sock.poll(100):
                await sock.recv_multipart()
                tally.ok(None)
    finally:
        sock.close(0)


async def _main(kind: str, spec: dict[str, Any]) -> dict[str, Any]:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    tally = Tally(spec.get("clients", 1), spec.get("rate_hz"))
    try:
        if kind == "uds":  # python-can's socketcand client blocks: a thread of its own
            await asyncio.to_thread(_uds, spec, stop, tally)
        else:
            await {"modbus": _modbus, "opcua": _opcua, "telemetry": _telemetry}[kind](
                spec, stop, tally
            )
    except Exception as err:  # the generator itself failed: say so in the result
        tally.error(f"{type(err).__name__}: {err}")
    return tally.result()


def _port(describe: str) -> int:
    m = re.search(r":(\d+)", describe.split("://", 1)[-1])
    if m is None:
        raise ValueError(f"no port in {describe!r}")
    return int(m.group(1))


def specs(endpoints: dict[str, str], level: str, until: float) -> dict[str, dict[str, Any]]:
    """Return the generators of ``level`` (``none``: the telemetry subscriber only).

    :param endpoints: what :func:`bench_server.app.run_server` hands its ``ready`` callback.
    """
    out: dict[str, dict[str, Any]] = {}
    if "telemetry" in endpoints:
        out["telemetry"] = {"endpoint": endpoints["telemetry"], "clients": 1}
    if level == "full":
        n, hz = FULL["modbus"]
        out["modbus"] = {"port": _port(endpoints["modbus"]), "unit": 1, "clients": n, "rate_hz": hz}
        url = endpoints["opcua"].split()[0]
        ns = re.search(r"ns '([^']+)'", endpoints["opcua"])
        out["opcua"] = {"url": url, "namespace": ns.group(1) if ns else "urn:bench-server:plc",
                        "clients": 1, "rate_hz": FULL["opcua"][1]}  # fmt: skip
        chan = endpoints["socketcand"].rsplit(" bus ", 1)[-1]
        out["uds"] = {"port": _port(endpoints["socketcand"]), "channel": chan, "clients": 1,
                      "rate_hz": FULL["uds"][1]}  # fmt: skip
    for spec in out.values():
        spec["until"] = until - MARGIN_S
    return out


def prepare(level: str) -> dict[str, subprocess.Popen[str]]:
    """Start the generators of ``level``, each in a process of its own, to wait for a spec."""
    out = {}
    for kind in ("telemetry", *(FULL if level == "full" else ())):
        out[kind] = subprocess.Popen(
            [sys.executable, "-m", "bench_server.benchmarks.load", kind],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
    return out


def warm(procs: dict[str, subprocess.Popen[str]]) -> None:
    """Wait until each prepared generator has done its imports (or died: EOF)."""
    for proc in procs.values():
        assert proc.stdout is not None
        proc.stdout.readline()


def go(procs: dict[str, subprocess.Popen[str]], endpoints: dict[str, str], until: float) -> None:
    """Hand each prepared generator its spec: the load starts (the telemetry's needs it on)."""
    level = "full" if "modbus" in procs else "none"
    todo = specs(endpoints, level, until)
    for kind, proc in procs.items():
        assert proc.stdin is not None
        with contextlib.suppress(OSError):  # a generator that died is reported by collect
            proc.stdin.write(json.dumps(todo[kind]) + "\n" if kind in todo else "\n")
            proc.stdin.flush()  # left open: collect's communicate closes it


def collect(procs: dict[str, subprocess.Popen[str]], timeout_s: float = 20.0) -> dict[str, Any]:
    """Stop what still runs (SIGTERM) after ``timeout_s``; return each generator's result."""
    out: dict[str, Any] = {}
    end = time.monotonic() + timeout_s
    for kind, proc in procs.items():
        try:
            text, err = proc.communicate(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                text, err = proc.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                text, err = proc.communicate()
        try:
            out[kind] = json.loads(text.strip().splitlines()[-1])
        except (ValueError, IndexError):
            out[kind] = {"errors": 1, "requests": 0, "first_error": err.strip()[-300:]}
    return out


def _serve(kind: str) -> dict[str, Any]:
    """Import the kind's client library, wait for the spec on stdin, run it."""
    import importlib

    for mod in {"modbus": "pymodbus.client", "opcua": "asyncua.client.client", "uds": "can",
                "telemetry": "zmq.asyncio"}[kind].split():  # fmt: skip
        importlib.import_module(mod)
    print("warm", flush=True)
    line = sys.stdin.readline()
    if not line.strip():  # the server did not come up
        return {"requests": 0, "errors": 0, "first_error": "no spec: not started"}
    return asyncio.run(_main(kind, json.loads(line)))


if __name__ == "__main__":
    print(json.dumps(_serve(sys.argv[1])), flush=True)
