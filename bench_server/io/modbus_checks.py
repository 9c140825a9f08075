"""Request checks of the Modbus Application Protocol Specification V1.1b3, before decoding.

The spec's state diagram for each function code checks, in this order: the function code is
supported (else exception 01), the quantity and byte count are within limits and consistent
with each other and with the PDU's length (else 03), the addresses exist (else 02, checked
by the process image), the request could be carried out (else 04).  :func:`check` does the
first two on the raw request PDU (function byte first), so that a strict client gets the
spec's exception, with the request's function code and the high bit set, whatever the
decoder of the Modbus library would make of it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

ILLEGAL_FUNCTION = 0x01
ILLEGAL_VALUE = 0x03

MAX_READ_BITS = 0x07D0  # FC01/02: 2000 coils / discrete inputs
MAX_READ_WORDS = 0x007D  # FC03/04, FC17 read part: 125 registers
MAX_WRITE_BITS = 0x07B0  # FC0F: 1968 coils
MAX_WRITE_WORDS = 0x007B  # FC10: 123 registers
MAX_RW_WRITE_WORDS = 0x0079  # FC17 write part: 121 registers
COIL_VALUES = (b"\x00\x00", b"\xff\x00")  # FC05: OFF, ON
# FC08 sub-functions of the spec (05-09, 13 and 15- are reserved)
DIAGNOSTICS = frozenset((0x00, 0x01, 0x02, 0x03, 0x04, *range(0x0A, 0x13), 0x14))
READ_DEVICE_ID = 0x0E  # FC2B's MEI type served (0x0D, CANopen, is not)


def _u16(data: bytes, at: int) -> int:
    return int.from_bytes(data[at : at + 2], "big")


def _read(limit: int) -> Callable[[bytes], int | None]:
    """FC01-04: starting address, quantity 1..limit."""

    def check(data: bytes) -> int | None:
        ok = len(data) == 4 and 1 <= _u16(data, 2) <= limit
        return None if ok else ILLEGAL_VALUE

    return check


def _write_multiple(limit: int, bytes_for: Callable[[int], int]) -> Callable[[bytes], int | None]:
    """FC0F/10: starting address, quantity 1..limit, byte count, that many bytes."""

    def check(data: bytes) -> int | None:
        if len(data) < 5:
            return ILLEGAL_VALUE
        n, count = _u16(data, 2), data[4]
        ok = 1 <= n <= limit and count == bytes_for(n) and len(data) == 5 + count
        return None if ok else ILLEGAL_VALUE

    return check


def _write_coil(data: bytes) -> int | None:
    """FC05: output address, value 0x0000 or 0xFF00."""
    return None if len(data) == 4 and data[2:] in COIL_VALUES else ILLEGAL_VALUE


def _length(n: int) -> Callable[[bytes], int | None]:
    """Check a fixed length: FC06 (address, value), FC16 (address, masks), none (07, 0B...)."""
    return lambda data: None if len(data) == n else ILLEGAL_VALUE


def _read_write(data: bytes) -> int | None:
    """FC17: read address, read quantity 1..125, write address, quantity 1..121, byte count."""
    if len(data) < 9:
        return ILLEGAL_VALUE
    reads, writes, count = _u16(data, 2), _u16(data, 6), data[8]
    ok = (
        1 <= reads <= MAX_READ_WORDS
        and 1 <= writes <= MAX_RW_WRITE_WORDS
        and count == 2 * writes
        and len(data) == 9 + count
    )
    return None if ok else ILLEGAL_VALUE


def _diagnostics(data: bytes) -> int | None:
    """FC08: sub-function (01 if not one of the spec's), data: any for 00, else one word."""
    if len(data) < 2:
        return ILLEGAL_VALUE
    if _u16(data, 0) not in DIAGNOSTICS:
        return ILLEGAL_FUNCTION
    return None if _u16(data, 0) == 0 or len(data) == 4 else ILLEGAL_VALUE


def _device_id(data: bytes) -> int | None:
    """FC2B: MEI type 0x0E (else 01), read device id code 1..4, object id (02: the library)."""
    if data[:1] != bytes((READ_DEVICE_ID,)):
        return ILLEGAL_FUNCTION if data else ILLEGAL_VALUE
    return None if len(data) == 3 and 1 <= data[1] <= 4 else ILLEGAL_VALUE


CHECKS: dict[int, Callable[[bytes], int | None]] = {
    0x01: _read(MAX_READ_BITS),
    0x02: _read(MAX_READ_BITS),
    0x03: _read(MAX_READ_WORDS),
    0x04: _read(MAX_READ_WORDS),
    0x05: _write_coil,
    0x06: _length(4),
    0x0F: _write_multiple(MAX_WRITE_BITS, lambda n: (n + 7) // 8),
    0x10: _write_multiple(MAX_WRITE_WORDS, lambda n: 2 * n),
    0x16: _length(6),
    0x17: _read_write,
    0x08: _diagnostics,
    0x2B: _device_id,
    **dict.fromkeys((0x07, 0x0B, 0x0C, 0x11), _length(0)),  # no data
}
"""The function codes served.  Not served (exception 01): file records (0x14, 0x15) and the
FIFO queue (0x18), which the bench PLC does not have, and every other code."""


def check(pdu: bytes) -> int | None:
    """Return the exception code the spec requires for the request ``pdu`` (``None``: serve it)."""
    checker = CHECKS.get(pdu[0]) if pdu else None
    if checker is None:
        return ILLEGAL_FUNCTION
    return checker(pdu[1:])
