"""The ``doip`` endpoint kind: the TCU's DoIP entity (ISO 13400-2) on asyncio, TCP and UDP.

TCP_DATA: every tester has its own socket.  A socket is activated by a routing activation
(0x0005 -> 0x0006) with a source address from ``doip.tester_addresses``; then its diagnostic
messages (0x8001) to the TCU's logical (or functional) address are acknowledged at once
(0x8002) and queued for the cycle, which hands them to the station's one UDS server
(``uds_request(payload, channel)``, the channel being ``doip:<socket number>``).  The responses
go back as diagnostic messages from the TCU's logical address to that tester only: the
immediate ones from the drain (or, in the split mode, when the cycle's answer comes), the
station's own ones (``7F 31 78`` and a routine's final answer) from ``uds_routed``
(:mod:`bench_server.station.uds_routes`).  The initial inactivity timer closes a socket that is
not activated in time, the general inactivity timer one that stays silent.

UDP_DISCOVERY: vehicle identification (0x0001, by EID 0x0002, by VIN 0x0003), entity status
(0x4001) and power mode (0x4003) requests are answered to their sender only; nothing is ever
broadcast or multicast (no vehicle announcement at start).  Codec and header checks:
:mod:`bench_server.io.doip`.
"""

from __future__ import annotations

import asyncio
import itertools
import socket
import time
from collections import Counter, deque
from typing import TYPE_CHECKING, Any

from bench_server.io import doip
from bench_server.io.endpoint import Endpoint, cannot_listen

if TYPE_CHECKING:
    from bench_server.config.doip import DoipConfig
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station


#: negative response codes not sent to a functionally addressed request (ISO 14229-1)
SUPPRESSED = frozenset({0x11, 0x12, 0x31, 0x7E, 0x7F})


class Tester:
    """One TCP_DATA socket and what the entity knows of it."""

    def __init__(self, n: int, writer: asyncio.StreamWriter) -> None:
        """Take a socket just connected (not activated)."""
        self.n = n
        self.channel = f"doip:{n}"
        self.writer = writer
        self.sa: int | None = None  # the source address activated on this socket
        self.opened_s = self.last_s = time.monotonic()
        self.alive: asyncio.Future[bool] | None = None  # an alive check waiting for 0x0008

    def deadline(self, initial_s: float, general_s: float) -> float:
        """Return when the socket is closed if nothing happens (monotonic seconds)."""
        return self.opened_s + initial_s if self.sa is None else self.last_s + general_s


class DoipServer:
    """The DoIP entity: TCP_DATA and UDP_DISCOVERY sockets, testers, the request queue.

    :param cfg: the ``[doip]`` section.
    :param vin: the VIN announced (``[tcu] vin``).
    """

    def __init__(self, cfg: DoipConfig, vin: str) -> None:
        """Nothing bound yet (:meth:`start`)."""
        self.cfg, self.vin = cfg, vin
        self.version = cfg.protocol_version
        self.eid, self.gid = bytes.fromhex(cfg.eid), bytes.fromhex(cfg.gid)
        self.tcp_port, self.udp_port = cfg.tcp_port, cfg.udp_port
        self.testers: dict[int, Tester] = {}
        self.requests: deque[tuple[bytes, str]] = deque()  # UDS request, its channel
        self.queued_bytes = 0
        self.counters: Counter[str] = Counter()
        self._ids = itertools.count(1)
        self._server: asyncio.Server | None = None
        self._udp: asyncio.DatagramTransport | None = None

    async def start(self) -> None:
        """Listen on TCP_DATA (raises OSError when the port is taken)."""
        c = self.cfg
        self._server = await asyncio.start_server(self._serve, c.host, c.tcp_port)
        self.tcp_port = self._server.sockets[0].getsockname()[1]

    async def start_udp(self) -> None:
        """Bind UDP_DISCOVERY (raises OSError when the port is taken)."""
        c = self.cfg
        sock = socket.socket(
            socket.AF_INET6 if ":" in c.host else socket.AF_INET, socket.SOCK_DGRAM
        )
        try:
            sock.bind((c.host, c.udp_port))  # no SO_BROADCAST, no multicast group: unicast only
        except OSError:
            sock.close()
            raise
        transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: _Discovery(self), sock=sock
        )
        self._udp = transport
        self.udp_port = transport.get_extra_info("sockname")[1]

    # -- sending -----------------------------------------------------------------------
    def send(self, t: Tester, ptype: int, payload: bytes) -> None:
        """Write one message to a tester's socket."""
        if not t.writer.is_closing():
            t.writer.write(doip.message(self.version, ptype, payload))
            t.last_s = time.monotonic()

    def respond(self, channel: str, response: bytes) -> None:
        """Send one UDS response to the tester whose channel it is (gone: dropped, counted).

        A functionally addressed request's channel ends in ``:f``: its negative responses
        0x11, 0x12, 0x31, 0x7E and 0x7F are not sent (ISO 14229-1, functional addressing).
        """
        _, n, *fn = channel.split(":") if channel.startswith("doip:") else ("", "-1")
        t = self.testers.get(int(n))
        if t is None or t.sa is None or t.writer.is_closing():
            self.counters["responses_dropped"] += 1
            return
        if fn and len(response) == 3 and response[0] == 0x7F and response[2] in SUPPRESSED:
            self.counters["functional_suppressed"] += 1
            return
        self.send(
            t, doip.DIAGNOSTIC_MESSAGE, doip.diagnostic(self.cfg.logical_address, t.sa, response)
        )
        self.counters["responses"] += 1

    # -- the cycle's side --------------------------------------------------------------
    def drain(self, station: Station) -> None:
        """Hand the queued requests to the station; send what it answers at once."""
        while self.requests:
            data, channel = self.requests.popleft()
            self.queued_bytes -= len(data)
            for r in station.uds_request(data, channel):
                self.respond(channel, r)

    def send_routed(self, station: Station) -> None:
        """Send the station's responses to DoIP testers (``uds_routed``)."""
        routed = station.uds_routed
        while routed:
            self.respond(*routed.popleft())

    # -- one tester --------------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        t = Tester(next(self._ids), writer)
        self.testers[t.n] = t
        self.counters["connections"] += 1
        c = self.cfg
        dec = doip.StreamDecoder(self.version, c.max_payload_bytes)
        try:
            while not dec.closed:
                left = t.deadline(c.initial_inactivity_s, c.general_inactivity_s)
                try:
                    data = await asyncio.wait_for(reader.read(65536), left - time.monotonic())
                except TimeoutError:
                    if time.monotonic() < t.deadline(
                        c.initial_inactivity_s, c.general_inactivity_s
                    ):
                        continue  # something was sent meanwhile: the timer started again
                    self.counters["initial_timeouts" if t.sa is None else "general_timeouts"] += 1
                    break
                if not data:
                    break
                t.last_s = time.monotonic()
                free = max(0, c.buffer_bytes - self.queued_bytes)
                if not await self._messages(t, dec.feed(data, free)):
                    break
        except ConnectionError:
            pass
        finally:
            self._gone(t)

    async def _messages(self, t: Tester, got: list[doip.Received | doip.Refused]) -> bool:
        """Handle what a tester sent; return False to close its socket."""
        for m in got:
            if isinstance(m, doip.Refused):
                self.counters[f"generic_nack_{m.code:02x}"] += 1
                self.send(t, doip.GENERIC_NACK, bytes((m.code,)))
                if m.close:
                    return False
            elif m.ptype == doip.ROUTING_ACTIVATION_REQUEST:
                if not await self._activate(t, m.payload):
                    return False
            elif m.ptype == doip.DIAGNOSTIC_MESSAGE:
                if not self._diagnostic(t, m.payload):
                    return False
            elif m.ptype == doip.ALIVE_CHECK_REQUEST:  # a tester asking us (doipclient does)
                self.send(t, doip.ALIVE_CHECK_RESPONSE, self.cfg.logical_address.to_bytes(2, "big"))
            elif m.ptype == doip.ALIVE_CHECK_RESPONSE and t.alive and not t.alive.done():
                t.alive.set_result(True)
        return True

    def _gone(self, t: Tester) -> None:
        self.testers.pop(t.n, None)
        if t.alive is not None and not t.alive.done():
            t.alive.set_result(False)
        t.sa = None
        t.writer.close()

    async def _alive(self, t: Tester) -> bool:
        """Alive-check a tester's socket; close it if it does not answer in time."""
        if t.alive is None or t.alive.done():
            t.alive = asyncio.get_running_loop().create_future()
            self.send(t, doip.ALIVE_CHECK_REQUEST, b"")
        try:
            ok = await asyncio.wait_for(asyncio.shield(t.alive), self.cfg.alive_check_s)
        except TimeoutError:
            ok = False
        if not ok:
            self.counters["alive_check_closed"] += 1
            self._gone(t)
        return ok

    async def _activate(self, t: Tester, payload: bytes) -> bool:
        """Routing activation (ISO 13400-2:2012 figure "routing activation handler")."""
        c = self.cfg
        sa, kind, oem = doip.routing_request(payload)
        lo, hi = c.tester_addresses
        if not lo <= sa <= hi:
            code = doip.RA_UNKNOWN_SOURCE
        elif kind not in c.activation_types:
            code = doip.RA_UNSUPPORTED_TYPE
        elif t.sa is not None and t.sa != sa:
            code = doip.RA_DIFFERENT_SOURCE
        else:
            code = await self._sockets(t, sa)
        if code == doip.RA_SUCCESS and c.authentication is not None and oem != c.authentication:
            code = doip.RA_MISSING_AUTHENTICATION
        if code == doip.RA_SUCCESS:
            t.sa = sa
        self.counters[f"routing_{code:02x}"] += 1
        self.send(
            t, doip.ROUTING_ACTIVATION_RESPONSE, doip.routing_response(sa, c.logical_address, code)
        )
        return code in (doip.RA_SUCCESS, doip.RA_MISSING_AUTHENTICATION)

    async def _sockets(self, t: Tester, sa: int) -> int:
        """Check the sockets: ``sa`` active elsewhere, or every socket taken (alive checks)."""
        if t.sa == sa:
            return doip.RA_SUCCESS  # activated again with the same address
        other = next((o for o in self.testers.values() if o.sa == sa and o is not t), None)
        if other is not None and await self._alive(other):
            return doip.RA_SOURCE_ELSEWHERE
        active = [o for o in self.testers.values() if o.sa is not None and o is not t]
        if len(active) >= self.cfg.max_testers:
            alive = await asyncio.gather(*(self._alive(o) for o in active))
            if sum(alive) >= self.cfg.max_testers:
                return doip.RA_ALL_SOCKETS_ACTIVE
        return doip.RA_SUCCESS

    def _diagnostic(self, t: Tester, payload: bytes) -> bool:
        """NACK a diagnostic message, or ACK it and queue it for the cycle; False: close."""
        c = self.cfg
        sa, ta, data = doip.diagnostic_parts(payload)
        if t.sa is None or sa != t.sa:
            self.counters["diag_nack_02"] += 1
            self.send(
                t, doip.DIAGNOSTIC_NACK, doip.diagnostic_ack(ta, sa, doip.DIAG_INVALID_SOURCE)
            )
            return False
        if ta not in (c.logical_address, c.functional_address):
            self.counters["diag_nack_03"] += 1
            self.send(
                t, doip.DIAGNOSTIC_NACK, doip.diagnostic_ack(ta, sa, doip.DIAG_UNKNOWN_TARGET)
            )
            return True
        self.send(t, doip.DIAGNOSTIC_ACK, doip.diagnostic_ack(ta, sa, 0x00))
        self.requests.append((data, t.channel + (":f" if ta != c.logical_address else "")))
        self.queued_bytes += len(data)
        self.counters["requests"] += 1
        return True

    # -- UDP_DISCOVERY -------------------------------------------------------------------
    def datagram(self, data: bytes, addr: Any) -> bytes | None:
        """Return the answer to one UDP datagram (None: none)."""
        c = self.cfg
        m = doip.check_datagram(data, self.version, c.max_payload_bytes)
        self.counters["udp_requests"] += 1
        if m is None:
            return None
        if isinstance(m, doip.Refused):
            self.counters[f"generic_nack_{m.code:02x}"] += 1
            return doip.message(self.version, doip.GENERIC_NACK, bytes((m.code,)))
        p = m.ptype
        if (
            p == doip.VEHICLE_ID_REQUEST
            or (p == doip.VEHICLE_ID_REQUEST_EID and m.payload == self.eid)
            or (p == doip.VEHICLE_ID_REQUEST_VIN and m.payload == self.vin.encode("ascii"))
        ):
            body = doip.vehicle_identification(self.vin, c.logical_address, self.eid, self.gid)
            return doip.message(self.version, doip.VEHICLE_ANNOUNCEMENT, body)
        if p == doip.ENTITY_STATUS_REQUEST:
            active = sum(o.sa is not None for o in self.testers.values())
            body = doip.entity_status(c.max_testers, active, c.max_payload_bytes)
            return doip.message(self.version, doip.ENTITY_STATUS_RESPONSE, body)
        if p == doip.POWER_MODE_REQUEST:
            return doip.message(self.version, doip.POWER_MODE_RESPONSE, b"\x01")  # ready
        return None  # an EID or VIN that is not ours: no answer

    async def close(self) -> None:
        """Stop listening, close every tester's socket and the UDP socket (idempotent)."""
        if self._server is not None:
            self._server.close()
        for t in list(self.testers.values()):
            self._gone(t)
        if self._udp is not None:
            self._udp.close()
        if self._server is not None:
            await self._server.wait_closed()
            self._server = None

    def status(self) -> dict[str, Any]:
        """Ports, testers connected and activated, counters."""
        return {
            "tcp_port": self.tcp_port, "udp_port": self.udp_port,
            "connected": len(self.testers),
            "activated": sum(t.sa is not None for t in self.testers.values()),
            "queued_requests": len(self.requests), **dict(sorted(self.counters.items())),
        }  # fmt: skip


class _Discovery(asyncio.DatagramProtocol):
    def __init__(self, server: DoipServer) -> None:
        self.server = server
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        reply = self.server.datagram(data, addr)
        if reply is not None and self.transport is not None:
            self.transport.sendto(reply, addr)  # unicast, to the sender only


class DoipKind(Endpoint):
    """The ``doip`` endpoint kind (see the module)."""

    name = "doip"
    status_path = ("doip",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the sockets open in :meth:`open`."""
        self._cfg = ctx.cfg
        self.server: DoipServer | None = None

    async def open(self) -> None:
        """Listen on TCP and UDP; a port in use is a ConfigError naming it."""
        d = self._cfg.doip
        self.server = server = DoipServer(d, self._cfg.tcu.vin)
        for start, field, what, port in (
            (server.start, "doip.tcp_port", "DoIP", d.tcp_port),
            (server.start_udp, "doip.udp_port", "DoIP (UDP)", d.udp_port),
        ):
            try:
                await start()
            except OSError as err:
                await server.close()
                raise cannot_listen(field, what, f"{d.host}:{port}", err) from err

    def drain(self, station: Station) -> None:
        """Hand the testers' requests to the UDS server; send its immediate answers."""
        assert self.server is not None
        self.server.drain(station)

    def emit(self, station: Station, k: int) -> None:
        """Send the station's own UDS responses to the testers that started the routine."""
        self.send_routed(station)

    def send_routed(self, station: Station) -> None:
        """Send ``station.uds_routed`` (the split mode calls it when the cycle's answer comes)."""
        assert self.server is not None
        self.server.send_routed(station)

    def status(self) -> dict[str, Any] | None:
        """Ports and counters."""
        return self.server.status() if self.server is not None else None

    def describe(self) -> str:
        """Where it listens and the TCU's address."""
        d, s = self._cfg.doip, self.server
        tcp, udp = (s.tcp_port, s.udp_port) if s is not None else (d.tcp_port, d.udp_port)
        return f"tcp://{d.host}:{tcp} udp {udp}, TCU 0x{d.logical_address:04X}"

    async def close(self) -> None:
        """Stop serving."""
        if self.server is not None:
            await self.server.close()


def make(ctx: EndpointContext) -> DoipKind:
    """Registry factory of the ``doip`` kind."""
    return DoipKind(ctx)
