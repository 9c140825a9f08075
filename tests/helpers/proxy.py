"""A TCP proxy between a client and a real server that can lose one message on purpose.

The client connects to :attr:`TcpProxy.port`; each connection gets its own connection to the
server, and two threads copy the bytes, one message at a time (the protocol's framing:
:func:`modbus_frames`, :func:`socketcand_frames`). A :class:`Rule` armed with :meth:`arm`
fires once, on the first message in its direction that matches: ``"drop"`` loses the message
(the connection stays), ``"close"`` closes both sides of that connection instead of forwarding
it. What fired is in :attr:`TcpProxy.fired`. A proxy, not a mock: both ends are the real
client and the real server, and everything else passes unchanged.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from collections.abc import Callable


def modbus_frames(buf: bytes) -> tuple[list[bytes], bytes]:
    """Modbus/TCP ADUs: the MBAP header's length field (bytes 4-5) counts from byte 6."""
    out = []
    while len(buf) >= 6 and len(buf) >= 6 + struct.unpack(">H", buf[4:6])[0]:
        n = 6 + struct.unpack(">H", buf[4:6])[0]
        out.append(buf[:n])
        buf = buf[n:]
    return out, buf


def socketcand_frames(buf: bytes) -> tuple[list[bytes], bytes]:
    """socketcand's ``< ... >`` elements (each up to and including its ``>``)."""
    out = []
    while (end := buf.find(b">")) >= 0:
        out.append(buf[: end + 1])
        buf = buf[end + 1 :]
    return out, buf


def socketcand_id(msg: bytes) -> int | None:
    """The CAN id of a ``< frame ID SEC.USEC DATA >`` element, else None."""
    parts = msg.strip().strip(b"<>").split()
    if len(parts) >= 2 and parts[0] == b"frame":
        return int(parts[1], 16)
    return None


@dataclass
class Rule:
    """Fires once on the first matching message in ``direction``."""

    direction: Literal["up", "down"]  #: up: client -> server; down: server -> client
    match: Callable[[bytes], bool]
    action: Literal["drop", "close"]


class TcpProxy:
    """A loopback TCP proxy to ``127.0.0.1:target_port`` (see the module docstring)."""

    def __init__(self, target_port: int, framing: Callable[[bytes], tuple[list[bytes], bytes]]):
        self.target_port, self.framing = target_port, framing
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self.listener.getsockname()[1]
        self.accepted = 0  #: client connections so far
        self.fired: list[tuple[Rule, bytes]] = []
        self._rules: list[Rule] = []
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def arm(self, rule: Rule) -> None:
        """Add a rule; it fires once."""
        with self._lock:
            self._rules.append(rule)

    def _fire(self, direction: str, msg: bytes) -> str | None:
        with self._lock:
            for r in self._rules:
                if r.direction == direction and r.match(msg):
                    self._rules.remove(r)
                    self.fired.append((r, msg))
                    return r.action
        return None

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            server = socket.create_connection(("127.0.0.1", self.target_port))
            for s in (client, server):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self.accepted += 1
                self._socks += [client, server]
            threading.Thread(target=self._pump, args=(client, server, "up"), daemon=True).start()
            threading.Thread(target=self._pump, args=(server, client, "down"), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, direction: str) -> None:
        buf = b""
        try:
            while chunk := src.recv(65536):
                msgs, buf = self.framing(buf + chunk)
                for msg in msgs:
                    action = self._fire(direction, msg)
                    if action == "close":
                        raise ConnectionAbortedError
                    if action != "drop":
                        dst.sendall(msg)
        except OSError:
            pass
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def close(self) -> None:
        """Stop listening and close every connection."""
        self._closed = True
        self.listener.close()
        with self._lock:
            socks = list(self._socks)
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
