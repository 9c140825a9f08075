"""DoIP (ISO 13400-2) messages: the generic header, its checks and the payloads (sans-I/O).

Every message is a generic header ``!BBHL`` (protocol version, its inverse, payload type,
payload length) and the payload.  :class:`StreamDecoder` takes the bytes of one TCP stream and
applies the header checks in the order of ISO 13400-2:2012 (figure "generic DoIP header
handler"): pattern (version and inverse), payload type known (on this transport), length not
above the largest message, length within the memory free now, length right for the type.
Each failure is a generic header NACK (payload type 0x0000) with its code; after 0x00 and 0x04
the socket is closed, after 0x01, 0x02 and 0x03 the message is discarded and the stream goes
on.  :func:`check_datagram` does the same for one UDP datagram (one message each).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEADER = struct.Struct("!BBHL")
#: protocol version a vehicle identification request may carry instead of the entity's own
DEFAULT_VERSION = 0xFF

# payload types (ISO 13400-2:2012 table 17)
GENERIC_NACK = 0x0000
VEHICLE_ID_REQUEST = 0x0001
VEHICLE_ID_REQUEST_EID = 0x0002
VEHICLE_ID_REQUEST_VIN = 0x0003
VEHICLE_ANNOUNCEMENT = 0x0004  # vehicle announcement / identification response
ROUTING_ACTIVATION_REQUEST = 0x0005
ROUTING_ACTIVATION_RESPONSE = 0x0006
ALIVE_CHECK_REQUEST = 0x0007
ALIVE_CHECK_RESPONSE = 0x0008
ENTITY_STATUS_REQUEST = 0x4001
ENTITY_STATUS_RESPONSE = 0x4002
POWER_MODE_REQUEST = 0x4003
POWER_MODE_RESPONSE = 0x4004
DIAGNOSTIC_MESSAGE = 0x8001
DIAGNOSTIC_ACK = 0x8002
DIAGNOSTIC_NACK = 0x8003

# generic header NACK codes (table 19)
NACK_PATTERN = 0x00  # incorrect pattern format: close the socket
NACK_UNKNOWN_TYPE = 0x01
NACK_TOO_LARGE = 0x02
NACK_OUT_OF_MEMORY = 0x03
NACK_LENGTH = 0x04  # invalid payload length: close the socket
CLOSING_NACKS = frozenset({NACK_PATTERN, NACK_LENGTH})

# routing activation response codes (table 25)
RA_UNKNOWN_SOURCE = 0x00
RA_ALL_SOCKETS_ACTIVE = 0x01
RA_DIFFERENT_SOURCE = 0x02  # this socket is activated with another source address
RA_SOURCE_ELSEWHERE = 0x03  # the source address is active on another socket
RA_MISSING_AUTHENTICATION = 0x04  # the socket stays open
RA_UNSUPPORTED_TYPE = 0x06
RA_SUCCESS = 0x10

# diagnostic message NACK codes (table 27)
DIAG_INVALID_SOURCE = 0x02  # not the source address activated on this socket: close it
DIAG_UNKNOWN_TARGET = 0x03
DIAG_TOO_LARGE = 0x04
DIAG_OUT_OF_MEMORY = 0x05
DIAG_TARGET_UNREACHABLE = 0x06

#: payload types a tester may send over TCP_DATA, and over UDP
TCP_TYPES = frozenset(
    {ROUTING_ACTIVATION_REQUEST, ALIVE_CHECK_REQUEST, ALIVE_CHECK_RESPONSE, DIAGNOSTIC_MESSAGE}
)
UDP_TYPES = frozenset(
    {VEHICLE_ID_REQUEST, VEHICLE_ID_REQUEST_EID, VEHICLE_ID_REQUEST_VIN,
     ENTITY_STATUS_REQUEST, POWER_MODE_REQUEST}
)  # fmt: skip
#: payload lengths of the fixed-length types (a diagnostic message: at least 5)
LENGTHS: dict[int, tuple[int, ...]] = {
    VEHICLE_ID_REQUEST: (0,),
    VEHICLE_ID_REQUEST_EID: (6,),
    VEHICLE_ID_REQUEST_VIN: (17,),
    ROUTING_ACTIVATION_REQUEST: (7, 11),
    ALIVE_CHECK_REQUEST: (0,),
    ALIVE_CHECK_RESPONSE: (2,),
    ENTITY_STATUS_REQUEST: (0,),
    POWER_MODE_REQUEST: (0,),
}


def message(version: int, ptype: int, payload: bytes = b"") -> bytes:
    """Return one DoIP message: the generic header and ``payload``."""
    return HEADER.pack(version, version ^ 0xFF, ptype, len(payload)) + payload


def length_ok(ptype: int, n: int) -> bool:
    """Return whether ``n`` payload bytes are right for payload type ``ptype``."""
    if ptype == DIAGNOSTIC_MESSAGE:
        return n >= 5
    return n in LENGTHS.get(ptype, (n,))


def header_nack(
    header: bytes, version: int, types: frozenset[int], max_payload: int, free: int
) -> int | None:
    """Return the generic NACK code for a header (None: the message is taken).

    :param types: the payload types taken on this transport.
    :param free: bytes the entity can take now (out of memory above them).
    """
    ver, inv, ptype, n = HEADER.unpack(header)
    vehicle_id = ptype in (VEHICLE_ID_REQUEST, VEHICLE_ID_REQUEST_EID, VEHICLE_ID_REQUEST_VIN)
    if inv != ver ^ 0xFF or not (ver == version or (ver == DEFAULT_VERSION and vehicle_id)):
        return NACK_PATTERN
    if ptype not in types:
        return NACK_UNKNOWN_TYPE
    if n > max_payload:
        return NACK_TOO_LARGE
    if n > free:
        return NACK_OUT_OF_MEMORY
    if not length_ok(ptype, n):
        return NACK_LENGTH
    return None


@dataclass(frozen=True, slots=True)
class Received:
    """A message that passed the header checks."""

    ptype: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class Refused:
    """A header that failed its checks: the generic NACK to send, and whether to close."""

    code: int

    @property
    def close(self) -> bool:
        """Whether the socket is closed after the NACK (incorrect pattern, invalid length)."""
        return self.code in CLOSING_NACKS


class StreamDecoder:
    """The messages of one TCP stream, header checks applied (see the module).

    :param version: the entity's protocol version.
    :param max_payload: the largest payload taken (message too large above).
    """

    def __init__(self, version: int, max_payload: int) -> None:
        """Nothing received yet."""
        self.version, self.max_payload = version, max_payload
        self._buf = bytearray()
        self._skip = 0  # payload bytes of a refused message still to be discarded
        self.closed = False

    def feed(self, data: bytes, free: int) -> list[Received | Refused]:
        """Take received bytes; return the messages complete now and the refused headers.

        :param free: bytes the entity can take now (:func:`header_nack`).  After a
            :class:`Refused` that closes, nothing more is returned.
        """
        out: list[Received | Refused] = []
        if self.closed:
            return out
        buf = self._buf
        buf += data
        while True:
            if self._skip:
                n = min(self._skip, len(buf))
                del buf[:n]
                self._skip -= n
                if self._skip:
                    return out
            if len(buf) < HEADER.size:
                return out
            head = bytes(buf[: HEADER.size])
            _, _, ptype, n = HEADER.unpack(head)
            code = header_nack(head, self.version, TCP_TYPES, self.max_payload, free)
            if code is not None:
                out.append(Refused(code))
                if code in CLOSING_NACKS:
                    self.closed = True
                    buf.clear()
                    return out
                del buf[: HEADER.size]
                self._skip = n
                continue
            if len(buf) < HEADER.size + n:
                return out
            out.append(Received(ptype, bytes(buf[HEADER.size : HEADER.size + n])))
            del buf[: HEADER.size + n]
            free -= n


def check_datagram(data: bytes, version: int, max_payload: int) -> Received | Refused | None:
    """Return the one message of a UDP datagram, or its refusal (None: too short to answer)."""
    if len(data) < HEADER.size:
        return None
    head = data[: HEADER.size]
    n = HEADER.unpack(head)[3]
    code = header_nack(head, version, UDP_TYPES, max_payload, max_payload)
    if code is None and len(data) != HEADER.size + n:
        code = NACK_LENGTH
    return Refused(code) if code is not None else Received(HEADER.unpack(head)[2], data[8:])


# -- payloads -------------------------------------------------------------------------------
def vehicle_identification(
    vin: str, address: int, eid: bytes, gid: bytes, further: int = 0x00, sync: int = 0x00
) -> bytes:
    """Return the payload of a vehicle identification response (0x0004)."""
    return struct.pack("!17sH6s6sBB", vin.encode("ascii"), address, eid, gid, further, sync)


def routing_request(payload: bytes) -> tuple[int, int, int | None]:
    """Return a routing activation request's source address, type and OEM field (or None)."""
    sa, kind = struct.unpack_from("!HB", payload)
    oem = struct.unpack_from("!L", payload, 7)[0] if len(payload) == 11 else None
    return sa, kind, oem


def routing_response(tester: int, address: int, code: int) -> bytes:
    """Return the payload of a routing activation response (0x0006), ISO reserved field 0."""
    return struct.pack("!HHBL", tester, address, code, 0)


def diagnostic(source: int, target: int, data: bytes) -> bytes:
    """Return the payload of a diagnostic message (0x8001)."""
    return struct.pack("!HH", source, target) + data


def diagnostic_parts(payload: bytes) -> tuple[int, int, bytes]:
    """Return a diagnostic message's source address, target address and user data."""
    sa, ta = struct.unpack_from("!HH", payload)
    return sa, ta, payload[4:]


def diagnostic_ack(source: int, target: int, code: int) -> bytes:
    """Return the payload of a diagnostic message ACK (0x8002, code 0) or NACK (0x8003)."""
    return struct.pack("!HHB", source, target, code)


def entity_status(max_sockets: int, open_sockets: int, max_data: int) -> bytes:
    """Return the payload of an entity status response (0x4002): a DoIP node (type 0x01)."""
    return struct.pack("!BBBL", 0x01, max_sockets, min(open_sockets, 255), max_data)
