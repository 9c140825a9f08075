"""A socketcand-protocol server (raw mode over TCP) bridging the bench's CAN bus.

It lets a test automation on a machine without SocketCAN reach the bench with python-can's
``interface="socketcand"``.  The bridge is its own node on the bus (a second python-can bus
on the same channel), so it sees every frame of the bench and its sends reach the bench.

Protocol (socketcand, raw mode; no UDP beacon is sent)::

    server: < hi >                 client: < open CHANNEL >     server: < ok >
    client: < rawmode >            server: < ok >
    server: < frame ID SEC.USEC DATAHEX >        (every bus frame, ID 3 or 8 hex digits)
    client: < send ID DLC B0 B1 ... >            (bytes in hex)

A malformed command gets ``< error ... >`` and the connection stays open; a client that
sends more than ``max_line`` bytes without a closing ``>`` is disconnected.  A slow client
whose write buffer exceeds ``max_buffer`` loses frames (counted) instead of stalling anyone.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from bench_server.io.endpoint import Endpoint, cannot_listen
from bench_server.io.impair_tcp import ImpairedListener, layer_of, put_in_front

if TYPE_CHECKING:
    from bench_server.io.endpoint import EndpointContext


@dataclass
class BridgeCounters:
    """Counters of the bridge."""

    clients: int = 0
    to_clients: int = 0
    from_clients: int = 0
    dropped: int = 0
    bad_commands: int = 0


#: time between the answer to ``< rawmode >`` and the first frame to that client
RAW_DELAY_S = 0.05


class _Client:
    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        self.raw = False


class SocketcandServer:
    """TCP server speaking socketcand's raw mode.

    :param interface: python-can interface of the bench bus.
    :param channel: its channel; also the only bus name clients may open.
    :param host: bind address (loopback by default).
    :param port: TCP port (0 picks a free one).
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        host: str = "127.0.0.1",
        port: int = 29536,
        max_buffer: int = 1 << 20,
        max_line: int = 4096,
    ) -> None:
        """Open the bridge's own bus node (the TCP socket opens in :meth:`start`)."""
        self.bus = can.Bus(interface=interface, channel=channel)
        self.channel = channel
        self.host, self.port = host, port
        self.max_buffer, self.max_line = max_buffer, max_line
        self.counters = BridgeCounters()
        self._clients: set[_Client] = set()
        self._server: asyncio.Server | None = None
        self._notifier: can.Notifier | None = None
        self._closed = False

    async def start(self) -> None:
        """Listen and start forwarding bus frames."""
        self._server = await asyncio.start_server(
            self._serve, self.host, self.port, limit=self.max_line
        )
        self.port = self._server.sockets[0].getsockname()[1]
        self._notifier = can.Notifier(self.bus, [self._on_frame], loop=asyncio.get_running_loop())

    @staticmethod
    def format_frame(msg: can.Message) -> bytes:
        """``< frame ID SEC.USEC DATAHEX >`` for one bus frame."""
        fid = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        return f"< frame {fid} {msg.timestamp:.6f} {bytes(msg.data).hex().upper()} >".encode()

    def _broadcast(self, line: bytes, skip: _Client | None = None) -> None:
        for c in self._clients:
            if c is skip or not c.raw:
                continue
            if c.writer.transport.get_write_buffer_size() > self.max_buffer:
                self.counters.dropped += 1
                continue
            c.writer.write(line)
            self.counters.to_clients += 1

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        self._broadcast(self.format_frame(msg))

    def _handle(self, c: _Client, cmd: str) -> bytes | None:
        words = cmd.split()
        if not words:
            return b"< error empty command >"
        if words[0] == "open":
            if len(words) != 2 or words[1] != self.channel:
                return f"< error unknown bus {' '.join(words[1:])} >".encode()
            return b"< ok >"
        if words[0] == "rawmode":
            # frames follow a moment after the answer: a client that reads the answer with one
            # recv (python-can's socketcand interface) must not find frames glued to it
            asyncio.get_running_loop().call_later(RAW_DELAY_S, setattr, c, "raw", True)
            return b"< ok >"
        if words[0] == "send":
            try:
                fid, dlc = int(words[1], 16), int(words[2], 16)
                data = bytes(int(b, 16) for b in words[3:])
            except (ValueError, IndexError):
                return b"< error malformed send >"
            if not 0 <= dlc <= 8 or dlc != len(data) or not 0 <= fid <= 0x1FFFFFFF:
                return b"< error malformed send >"
            msg = can.Message(arbitration_id=fid, data=data, is_extended_id=len(words[1]) > 3)
            try:
                self.bus.send(msg, timeout=0.0)
            except (can.CanError, OSError):
                self.counters.dropped += 1
            self.counters.from_clients += 1
            msg.timestamp = msg.timestamp or 0.0
            self._broadcast(self.format_frame(msg), skip=c)
            return None
        return f"< error unknown command {words[0]} >".encode()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        c = _Client(writer)
        self._clients.add(c)
        self.counters.clients += 1
        buf = b""
        try:
            writer.write(b"< hi >")
            await writer.drain()
            while chunk := await reader.read(1024):
                buf += chunk
                while (start := buf.find(b"<")) >= 0 and (end := buf.find(b">", start)) >= 0:
                    reply = self._handle(c, buf[start + 1 : end].decode("ascii", "replace").strip())
                    buf = buf[end + 1 :]
                    if reply is not None:
                        if reply.startswith(b"< error"):
                            self.counters.bad_commands += 1
                        writer.write(reply)
                if len(buf) > self.max_line:
                    break  # no closing ">" in sight: drop the client
                if b"<" not in buf:
                    buf = b""
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._clients.discard(c)
            writer.close()

    async def close(self) -> None:
        """Stop listening, disconnect clients, shut the bus node down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._server is not None:
            self._server.close()
        for c in list(self._clients):
            c.writer.close()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
        self.bus.shutdown()
        if self._server is not None:
            await self._server.wait_closed()

    def status(self) -> dict[str, Any]:
        """Counters and the bound port."""
        return {"port": self.port, **vars(self.counters), "connected": len(self._clients)}


class SocketcandKind(Endpoint):
    """The ``socketcand`` endpoint kind: the bench bus for TCP clients.

    Clients: python-can's ``socketcand`` interface, the socketcand tools.
    """

    name = "socketcand"
    status_path = ("can", "socketcand")

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the bridge opens in :meth:`open`."""
        self._cfg = ctx.cfg
        self.bridge: SocketcandServer | None = None
        self._faults = layer_of(ctx)
        self.proxy: ImpairedListener | None = None

    async def open(self) -> None:
        """Open the bridge's bus node and listen (behind the fault layer's proxy when on)."""
        c, s = self._cfg.can, self._cfg.socketcand
        faults = self._faults
        try:
            host, port = ("127.0.0.1", 0) if faults is not None else (s.host, s.port)
            self.bridge = SocketcandServer(c.interface, c.channel, host, port)
            await self.bridge.start()
            if faults is not None:
                self.proxy = await put_in_front(
                    faults, "socketcand", s.host, s.port, self.bridge.port
                )
        except OSError as err:
            address = f"{s.host}:{s.port}"
            raise cannot_listen("socketcand.port", "socketcand", address, err) from err

    def status(self) -> dict[str, Any] | None:
        """Port (where clients connect), counters, clients."""
        if self.bridge is None:
            return None
        st = self.bridge.status()
        if self.proxy is not None:
            st["port"] = self.proxy.port
        return st

    def describe(self) -> str:
        """Where it listens and which bus it serves."""
        port = (
            self.proxy.port if self.proxy is not None
            else self.bridge.port if self.bridge is not None else self._cfg.socketcand.port
        )  # fmt: skip
        return f"tcp://{self._cfg.socketcand.host}:{port} bus {self._cfg.can.channel}"

    async def close(self) -> None:
        """Stop listening."""
        if self.proxy is not None:
            await self.proxy.close()
        if self.bridge is not None:
            await self.bridge.close()


def make(ctx: EndpointContext) -> SocketcandKind:
    """Registry factory of the ``socketcand`` kind."""
    return SocketcandKind(ctx)
