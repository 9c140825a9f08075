"""Where each TCP endpoint's byte stream ends one message: the fault layer's framers.

The proxy in front of a TCP endpoint (:mod:`bench_server.io.impair_tcp`) delays or drops whole
requests and answers, never half of one; these cut a stream into them by the protocol's own
length fields or delimiters.  A stream that is not the protocol passes on unchanged, for the
server behind to refuse.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator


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
