"""The fault layer in front of a TCP endpoint: a proxy with a release queue per connection.

A TCP endpoint with the fault layer on listens where it is configured with this proxy; its
protocol server (pymodbus, asyncua, python-snap7, the socketcand bridge) listens on an
ephemeral loopback port behind it.  Each accepted connection gets one upstream connection and
two pipes, one per direction (``to_bench``: requests, ``to_client``: answers).  A pipe cuts
its byte stream into the protocol's messages (:data:`FRAMERS`: Modbus MBAP by its length
field, OPC UA by its chunk header, S7 by its TPKT header, socketcand by ``< ... >``) so that
whole requests or answers are delayed or lost, never half of one.

Without an active impairment a message is written on at once (no extra wait).  With one it
is queued with its release time (arrival + delay draws, after the bandwidth budget, never
before the message ahead of it: TCP does not reorder) and the cycle releases it: every cycle
writes the messages whose release time is within half a period of now, so the realised delay
is the drawn one to within +-0.5 ms plus the cycle's wake latency.

Impairments (``[[fault]]`` kinds): ``delay``, ``loss`` (the message is discarded: a request
never reaches the server, an answer never reaches the client), ``stall`` (nothing is
released while it is active, then everything at once), ``close`` / ``reset`` (each open
connection is closed with FIN / reset with RST at the fault's start, or when it makes its
``after_requests + 1``-th request while the fault is active), ``refuse`` (the listening socket
is closed while the fault is active: connection refused), ``bandwidth`` (``bytes_per_s`` per
connection and direction).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import socket
import struct
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from bench_server.faults.layer import FaultLayer, Impairment


def _nodelay(transport: asyncio.BaseTransport) -> None:
    """Send small messages at once (Nagle off), as the servers behind the proxy do."""
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def modbus_frames(buf: bytearray) -> Iterator[bytes]:
    """Cut Modbus/TCP ADUs (MBAP header: length of what follows in bytes 4-5)."""
    while len(buf) >= 6:
        n = 6 + int.from_bytes(buf[4:6], "big")
        if len(buf) < n:
            return
        yield bytes(buf[:n])
        del buf[:n]


def opcua_frames(buf: bytearray) -> Iterator[bytes]:
    """Cut OPC UA binary chunks (header: 3-byte type, 1-byte chunk type, uint32 size)."""
    while len(buf) >= 8:
        n = int.from_bytes(buf[4:8], "little")
        if n < 8 or n > 1 << 24:  # not OPC UA: pass it on for the server to refuse
            n = len(buf)
        if len(buf) < n:
            return
        yield bytes(buf[:n])
        del buf[:n]


def tpkt_frames(buf: bytearray) -> Iterator[bytes]:
    """Cut ISO-on-TCP's TPKTs (RFC 1006: version 3, then the packet's length in bytes 2-3)."""
    while len(buf) >= 4:
        n = int.from_bytes(buf[2:4], "big")
        if buf[0] != 3 or n < 4:  # not TPKT: pass it on for the server to refuse
            n = len(buf)
        if len(buf) < n:
            return
        yield bytes(buf[:n])
        del buf[:n]


def socketcand_frames(buf: bytearray) -> Iterator[bytes]:
    """Cut socketcand's ``< ... >`` messages (and whatever stands between them)."""
    while (end := buf.find(b">")) >= 0:
        yield bytes(buf[: end + 1])
        del buf[: end + 1]
    if len(buf) > 65536:  # no closing ">": pass it on for the server to refuse
        yield bytes(buf)
        buf.clear()


#: endpoint -> how its byte stream is cut into messages
FRAMERS: dict[str, Callable[[bytearray], Iterator[bytes]]] = {
    "modbus": modbus_frames,
    "opcua": opcua_frames,
    "s7": tpkt_frames,
    "socketcand": socketcand_frames,
}


@dataclass
class ProxyCounters:
    """What the proxy did."""

    connections: int = 0
    messages: int = 0
    delayed: int = 0
    lost: int = 0
    closed: int = 0
    reset: int = 0
    refused_s: float = 0.0
    #: released messages, and their release time minus due time: sum and extremes (us)
    released: int = 0
    release_error_sum_us: float = 0.0
    release_error_min_us: float = 0.0
    release_error_max_us: float = 0.0


class _Pipe:
    """One direction of one connection: framing, impairment, release queue."""

    def __init__(self, conn: _Conn, direction: str) -> None:
        self.conn = conn
        self.direction = direction
        self.frames = FRAMERS[conn.proxy.endpoint]
        self.buf = bytearray()
        self.queue: collections.deque[tuple[int, bytes]] = collections.deque()
        self.last_ns = 0
        self.bw_next_ns = 0
        self.out: asyncio.Transport | None = None
        self.early: list[bytes] = []  # written before the upstream connection was up

    def feed(self, data: bytes) -> None:
        self.buf += data
        now = time.monotonic_ns()
        for msg in self.frames(self.buf):
            self.message(msg, now)

    def message(self, msg: bytes, now: int) -> None:
        proxy = self.conn.proxy
        proxy.counters.messages += 1
        imps = proxy.layer.active(proxy.endpoint)
        if self.direction == "to_bench" and not self.conn.request(imps):
            return  # the connection was closed on this request
        release = now
        held = False
        for imp in imps:
            if not imp.acts(self.direction):
                continue
            k = imp.kind
            if k == "loss" and imp.hit():
                proxy.counters.lost += 1
                return
            if k == "delay":
                release += imp.delay_ns()
                held = True
            elif k == "bandwidth":
                assert imp.spec.bytes_per_s is not None
                start = max(release, self.bw_next_ns)
                release = start + round(len(msg) * 1e9 / imp.spec.bytes_per_s)
                self.bw_next_ns = release
                held = True
            elif k == "stall":
                held = True
        if not held and not self.queue:
            self.write(msg)
            self.last_ns = now
            return
        proxy.counters.delayed += 1
        self.last_ns = max(self.last_ns, release)
        self.queue.append((self.last_ns, msg))
        proxy.pending.add(self)

    def write(self, msg: bytes) -> None:
        if self.out is None:
            self.early.append(msg)
        elif not self.out.is_closing():
            self.out.write(msg)

    def release(self, until_ns: int) -> bool:
        """Write what is due by ``until_ns``; return True when nothing is left."""
        q = self.queue
        if q and q[0][0] <= until_ns:
            c = self.conn.proxy.counters
            now = time.monotonic_ns()
            while q and q[0][0] <= until_ns:
                due, msg = q.popleft()
                self.write(msg)
                err = (now - due) / 1e3
                c.released += 1
                c.release_error_sum_us += err
                c.release_error_min_us = min(c.release_error_min_us, err)
                c.release_error_max_us = max(c.release_error_max_us, err)
        return not q


class _Back(asyncio.Protocol):
    """The upstream side: the protocol server's answers go to the client's pipe."""

    def __init__(self, conn: _Conn) -> None:
        self.conn = conn

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        _nodelay(transport)
        self.conn.up_connected(cast("asyncio.Transport", transport))  # uvloop's is no subclass

    def data_received(self, data: bytes) -> None:
        self.conn.to_client.feed(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.conn.close()


class _Conn(asyncio.Protocol):
    """One client connection: the front side, and the owner of both pipes."""

    def __init__(self, proxy: ImpairedListener) -> None:
        self.proxy = proxy
        self.front: asyncio.Transport | None = None
        self.back: asyncio.Transport | None = None
        self.to_bench = _Pipe(self, "to_bench")
        self.to_client = _Pipe(self, "to_client")
        self.requests: dict[int, int] = {}  # fault index -> requests since it started
        self._task: asyncio.Task[Any] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        transport = cast("asyncio.Transport", transport)  # uvloop's is no subclass
        _nodelay(transport)
        self.front = transport
        self.to_client.out = transport
        self.proxy.conns.add(self)
        self.proxy.counters.connections += 1
        self._task = asyncio.get_running_loop().create_task(self._connect())

    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            await loop.create_connection(lambda: _Back(self), *self.proxy.upstream)
        except OSError:
            self.close()

    def up_connected(self, transport: asyncio.Transport) -> None:
        self.back = transport
        if self.front is None or self.front.is_closing():
            transport.close()
            return
        for msg in self.to_bench.early:  # what the client sent while we connected
            transport.write(msg)
        self.to_bench.early.clear()
        self.to_bench.out = transport

    def data_received(self, data: bytes) -> None:
        self.to_bench.feed(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.close()

    def request(self, imps: tuple[Impairment, ...]) -> bool:
        """Count one request against the close/reset faults; False if it closed us."""
        for imp in imps:
            n = imp.spec.after_requests
            if imp.kind in ("close", "reset") and n is not None:
                seen = self.requests.get(imp.index, 0) + 1
                self.requests[imp.index] = seen
                if seen > n:
                    imp.hits += 1
                    self.end(reset=imp.kind == "reset")
                    return False
        return True

    def end(self, reset: bool) -> None:
        """Close the client's connection with FIN, or reset it with RST."""
        front = self.front
        if front is None or front.is_closing():
            return
        if reset:
            sock = front.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            self.proxy.counters.reset += 1
            front.abort()
        else:
            self.proxy.counters.closed += 1
            front.close()
        self.close()

    def close(self) -> None:
        for t in (self.front, self.back):
            if t is not None and not t.is_closing():
                t.close()
        self.proxy.conns.discard(self)
        self.proxy.pending.discard(self.to_bench)
        self.proxy.pending.discard(self.to_client)


class ImpairedListener:
    """The proxy of one TCP endpoint.

    :param layer: the run's fault layer.
    :param endpoint: the endpoint's name (``modbus``, ``opcua``, ``socketcand``).
    :param host: where clients connect (the endpoint's configured address).
    :param port: its port (0: a free one).
    :param upstream: the protocol server's ``(host, port)``.
    """

    def __init__(
        self, layer: FaultLayer, endpoint: str, host: str, port: int, upstream: tuple[str, int]
    ) -> None:
        """Prepare; :meth:`start` listens."""
        self.layer = layer
        self.endpoint = endpoint
        self.host, self.port = host, port
        self.upstream = upstream
        self.counters = ProxyCounters()
        self.conns: set[_Conn] = set()
        self.pending: set[_Pipe] = set()
        self._server: asyncio.Server | None = None
        self._refused_since: float | None = None

    async def start(self, serve: bool = True) -> None:
        """Bind and listen (``serve=False``: bind only, :meth:`serve` accepts later).

        :raises OSError: the address cannot be bound.
        """
        loop = asyncio.get_running_loop()
        self._server = await loop.create_server(
            lambda: _Conn(self), self.host, self.port, reuse_address=True, start_serving=serve
        )
        self.port = self._server.sockets[0].getsockname()[1]

    async def serve(self) -> None:
        """Accept connections (after ``start(serve=False)``, once the upstream is up)."""
        if self._server is not None:
            await self._server.start_serving()

    def stalled(self) -> bool:
        """Whether a stall holds every message back now."""
        return any(i.kind == "stall" for i in self.layer.active(self.endpoint))

    def release(self, until_ns: int) -> None:
        """Cycle side: write every queued message due by ``until_ns``."""
        if not self.pending or self.stalled():
            return
        for pipe in list(self.pending):
            if pipe.release(until_ns):
                self.pending.discard(pipe)

    async def fault_started(self, imp: Impairment) -> None:
        """Act on a fault's start: close/reset the open connections, stop listening."""
        if imp.spec.endpoint != self.endpoint:
            return
        if imp.kind in ("close", "reset") and imp.spec.after_requests is None:
            for c in list(self.conns):
                imp.hits += 1
                c.end(reset=imp.kind == "reset")
        elif imp.kind == "refuse" and self._server is not None:
            self._server.close()
            self._server = None
            self._refused_since = time.monotonic()

    async def fault_ended(self, imp: Impairment) -> None:
        """Act on a fault's end: listen again after a refusal."""
        if imp.spec.endpoint != self.endpoint:
            return
        if imp.kind == "refuse" and self._server is None:
            if self._refused_since is not None:
                self.counters.refused_s += time.monotonic() - self._refused_since
                self._refused_since = None
            await self.start()

    async def close(self) -> None:
        """Stop listening and drop every connection (idempotent)."""
        if self._server is not None:
            self._server.close()
            self._server = None
        for c in list(self.conns):
            c.close()

    def status(self) -> dict[str, Any]:
        """Counters, the open connections and the messages waiting."""
        return {
            **vars(self.counters),
            "open": len(self.conns),
            "queued": sum(len(p.queue) for p in self.pending),
            "upstream": f"{self.upstream[0]}:{self.upstream[1]}",
        }


def layer_of(ctx: Any) -> Any:
    """Return the run's fault layer endpoint (``faults``), or None when it is off."""
    return ctx.opened.get("faults")


async def put_in_front(
    faults: Any, endpoint: str, host: str, port: int, upstream_port: int, serve: bool = True
) -> ImpairedListener:
    """Listen at ``host:port`` for the endpoint served on loopback at ``upstream_port``.

    :param serve: accept at once (False: bind only; call ``serve()`` once the upstream is up).
    :raises OSError: ``host:port`` cannot be bound.
    """
    proxy = ImpairedListener(faults.layer, endpoint, host, port, ("127.0.0.1", upstream_port))
    await proxy.start(serve)
    faults.proxies[endpoint] = proxy
    return proxy
