"""DoIP testers for the tests: raw sockets (exact bytes) and udsoncan connections (CAN, DoIP)."""

from __future__ import annotations

import socket
import struct
import time
from typing import Any

import can
import isotp
from doipclient.client import DoIPClient
from doipclient.connectors import DoIPClientUDSConnector
from udsoncan.connections import PythonIsoTpConnection

TCU = 0x07E1


def msg(ptype: int, payload: bytes = b"", version: int = 2) -> bytes:
    """One DoIP message, header and payload."""
    return struct.pack("!BBHL", version, version ^ 0xFF, ptype, len(payload)) + payload


def activation(sa: int, kind: int = 0, oem: int | None = None) -> bytes:
    """A routing activation request (0x0005)."""
    body = struct.pack("!HBL", sa, kind, 0) + (b"" if oem is None else struct.pack("!L", oem))
    return msg(0x0005, body)


def diag(sa: int, ta: int, data: bytes) -> bytes:
    """A diagnostic message (0x8001)."""
    return msg(0x8001, struct.pack("!HH", sa, ta) + data)


class RawTester:
    """One TCP_DATA socket read message by message (exact bytes; None: closed or nothing)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.create_connection((host, port), timeout=5.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        self.closed = False

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def recv(self, timeout: float = 3.0) -> bytes | None:
        """The next whole message (header included), None when closed or after ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            if len(self.buf) >= 8:
                n = struct.unpack_from("!L", self.buf, 4)[0]
                if len(self.buf) >= 8 + n:
                    out, self.buf = self.buf[: 8 + n], self.buf[8 + n :]
                    return out
            left = end - time.monotonic()
            if left <= 0 or self.closed:
                return None
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(65536)
            except TimeoutError:
                return None
            except ConnectionError:
                chunk = b""
            if not chunk:
                self.closed = True
                return None
            self.buf += chunk

    def activate(self, sa: int, kind: int = 0, oem: int | None = None) -> bytes | None:
        self.send(activation(sa, kind, oem))
        return self.recv()

    def is_closed(self, timeout: float = 3.0) -> bool:
        """Whether the entity closed the socket (within ``timeout``, nothing else arriving)."""
        rest = self.recv(timeout)
        return rest is None and self.closed

    def close(self) -> None:
        self.sock.close()


def doip_connection(port: int, sa: int = 0x0E00, oem: int | None = None) -> Any:
    """An open udsoncan connection over a routing-activated DoIP socket (doipclient).

    :param oem: the OEM-specific field of the routing activation (authentication).
    """
    client = DoIPClient("127.0.0.1", TCU, tcp_port=port, client_logical_address=sa, vm_specific=oem)
    conn = DoIPClientUDSConnector(client, close_connection=True)
    conn.open()
    return conn


class CanUds:
    """A udsoncan connection over ISO-TP on the bench's bus via socketcand (and its bus)."""

    def __init__(self, port: int) -> None:
        self.bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port)
        self.notifier = can.Notifier(self.bus, [])
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9)
        params = {"blocking_send": True, "stmin": 0, "blocksize": 8}
        stack = isotp.NotifierBasedCanStack(self.bus, self.notifier, address=address, params=params)
        self.conn = PythonIsoTpConnection(stack)
        time.sleep(0.3)  # socketcand forwards frames a moment after raw mode (RAW_DELAY_S)

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()
