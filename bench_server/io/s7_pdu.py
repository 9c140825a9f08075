"""S7comm read and write jobs (function 0x04 and 0x05): parse the request, build the answer.

Pure functions over bytes, used by :mod:`bench_server.io.s7_endpoint` in front of
python-snap7's server for the two functions a PUT/GET client uses.  The layout is S7comm's:

* a job: header ``32 01 0000 <pdu ref> <param len> <data len>``; parameters ``<function>
  <item count>`` and per item ``12 0A 10 <transport size> <count:2> <DB:2> <area>
  <bit address:3>``; a write's data section holds per item ``00 <transport size>
  <length:2> <data>`` (the length in bits for sizes 03/04/05, in bytes for 07/09), each but
  the last padded to an even length;
* the answer: header ``32 03 0000 <pdu ref> <param len> <data len> <error class> <error
  code>``, parameters ``<function> <item count>``; a read's data section holds per item
  ``<return code> <transport size> <length:2> <data>`` (padded likewise), a write's one
  return code per item.

Return codes are :mod:`bench_server.core.s7map`'s (FF: success).  A job whose lengths do not
add up gets the header error 85 00 (as for a PDU of the wrong size) and no items.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

#: S7 word lengths (the item's transport size) -> bytes per element
ELEMENT = {0x01: 1, 0x02: 1, 0x03: 1, 0x04: 2, 0x05: 2, 0x06: 4, 0x07: 4, 0x08: 4}
BIT, TIMER, COUNTER = 0x01, 0x1D, 0x1C
AREA_DB = 0x84
#: the answer's transport size per word length (S7comm: 03 bit, 04 byte/word/dword, 05 integer,
#: 07 real, 09 octet string)
RESULT_SIZE = {0x01: 0x03, 0x02: 0x04, 0x03: 0x09, 0x04: 0x04, 0x05: 0x05, 0x06: 0x04,
               0x07: 0x05, 0x08: 0x07}  # fmt: skip
LENGTH_IN_BYTES = (0x03, 0x07, 0x09)  # answer/data transport sizes whose length counts bytes
READ, WRITE = 0x04, 0x05
MALFORMED = 0x8500
INVALID_TRANSPORT_SIZE = 0x06
OUT_OF_RANGE = 0x05
INCONSISTENT = 0x07
MAX_ITEMS = 20


@dataclass(frozen=True, slots=True)
class Item:
    """One item of a job: what to read or write."""

    word_len: int
    count: int
    db: int
    area: int
    address: int  # in bits

    @property
    def start(self) -> int:
        """The first byte."""
        return self.address >> 3

    @property
    def bit(self) -> int | None:
        """The bit of a BIT item (None: a byte-wise item)."""
        return self.address & 7 if self.word_len == BIT else None

    def nbytes(self) -> int | None:
        """Bytes it spans (None: a word length the bench does not serve)."""
        n = ELEMENT.get(self.word_len)
        return None if n is None else n * self.count

    def problem(self) -> int | None:
        """Return the code of an item that cannot be served whatever the block (None: none)."""
        if self.word_len in (TIMER, COUNTER) or self.word_len not in ELEMENT:
            return INVALID_TRANSPORT_SIZE
        if self.word_len == BIT and self.count != 1:
            return OUT_OF_RANGE  # an S7 CPU moves one bit per item
        if self.word_len != BIT and self.address & 7:
            return OUT_OF_RANGE  # a byte-wise item starts on a byte
        return None


def job(pdu: bytes) -> tuple[int, int, bytes, bytes] | None:
    """Split a read or write job: ``(function, pdu ref, parameters, data)``; None: another PDU."""
    if len(pdu) < 12 or pdu[0] != 0x32 or pdu[1] != 0x01 or pdu[10] not in (READ, WRITE):
        return None
    ref, plen, dlen = struct.unpack_from(">HHH", pdu, 4)
    if 10 + plen + dlen != len(pdu):
        return (pdu[10], ref, b"", b"")  # lengths that do not add up: malformed
    return pdu[10], ref, pdu[10 : 10 + plen], pdu[10 + plen :]


def items(params: bytes) -> list[Item] | None:
    """Parse the job's items (None: malformed: no items, too many, specs that do not parse)."""
    if len(params) < 2:
        return None
    n = params[1]
    if not 1 <= n <= MAX_ITEMS or len(params) != 2 + 12 * n:
        return None
    out = []
    for i in range(n):
        spec = params[2 + 12 * i : 14 + 12 * i]
        if spec[:3] != b"\x12\x0a\x10":
            return None
        word_len, count, db, area = struct.unpack_from(">BHHB", spec, 3)
        address = int.from_bytes(spec[9:12], "big")
        out.append(Item(word_len, count, db, area, address))
    return out


def write_data(data: bytes, n: int) -> list[bytes | None] | None:
    """Split a write's data per item (None: a transport size no write uses); None: malformed."""
    out: list[bytes | None] = []
    at = 0
    for i in range(n):
        if at + 4 > len(data):
            return None
        size, length = data[at + 1], struct.unpack_from(">H", data, at + 2)[0]
        nbytes = length if size in LENGTH_IN_BYTES else (length + 7) // 8
        if at + 4 + nbytes > len(data):
            return None
        out.append(
            data[at + 4 : at + 4 + nbytes] if size in (0x03, 0x04, 0x05, 0x07, 0x09) else None
        )
        at += 4 + nbytes + (nbytes % 2 if i < n - 1 else 0)
    return out if at == len(data) else None


def header(ref: int, plen: int, dlen: int, error: int = 0) -> bytes:
    """Build an answer's header (ACK_DATA, 12 bytes)."""
    return struct.pack(">BBHHHHH", 0x32, 0x03, 0, ref, plen, dlen, error)


def error_answer(ref: int, error: int) -> bytes:
    """Build a header-only answer with an error class and code (ACK, no parameters, no data)."""
    return struct.pack(">BBHHHHH", 0x32, 0x02, 0, ref, 0, 0, error)


def read_answer(ref: int, results: list[tuple[int, int, bytes]]) -> bytes:
    """Build the answer to a read: per item ``(return code, word length, data)``."""
    body = bytearray()
    for i, (code, word_len, data) in enumerate(results):
        if code != 0xFF:
            body += struct.pack(">BBH", code, 0x00, 0)
            continue
        size = RESULT_SIZE[word_len]
        length = len(data) if size in LENGTH_IN_BYTES else 8 * len(data)
        if word_len == BIT:
            length = 1
        body += struct.pack(">BBH", 0xFF, size, length) + data
        if i < len(results) - 1 and len(data) % 2:
            body += b"\x00"
    return header(ref, 2, len(body)) + bytes((READ, len(results))) + bytes(body)


def write_answer(ref: int, codes: list[int]) -> bytes:
    """Build the answer to a write: one return code per item."""
    return header(ref, 2, len(codes)) + bytes((WRITE, len(codes))) + bytes(codes)
