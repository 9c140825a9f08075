"""Modbus/TCP as a strict client sees it: exact bytes on a raw socket to a real endpoint.

Per the Modbus Application Protocol Specification V1.1b3 (section 6 and its state diagrams):
an unsupported function code gets ``fc | 0x80, 01``; a quantity or byte count out of the
function's limits, or inconsistent with the PDU, gets ``fc | 0x80, 03``; an address range
that leaves the map gets ``fc | 0x80, 02``.  Every limit is tried at the limit (served), at 0
and at limit + 1, every map end at its last address (served) and one beyond.  The map is as
large as the largest quantity: 2000 coils and discrete inputs, 125 holding and input
registers.  The MBAP header of every answer echoes the transaction id, protocol 0 and the
unit id.
"""

from __future__ import annotations

import socket
import struct
from typing import TYPE_CHECKING

import pytest

from bench_server.core.image import DType, Table, Tag
from tests.helpers.modbus_thread import ask, fixtures

if TYPE_CHECKING:
    from bench_server.io.modbus_endpoint import ModbusEndpoint

UNIT = 0x2A
BITS, WORDS = 2000, 125  # map size = the read limits of FC01/02 and FC03/04
TAGS = [
    *(Tag(f"c{a}", Table.COIL, a, DType.BOOL, writable=True) for a in range(BITS)),
    *(Tag(f"d{a}", Table.DISCRETE_INPUT, a, DType.BOOL) for a in range(BITS)),
    *(Tag(f"h{a}", Table.HOLDING, a, DType.UINT16, writable=True) for a in range(WORDS)),
    *(Tag(f"i{a}", Table.INPUT, a, DType.UINT16) for a in range(WORDS)),
]
# a pattern that differs per address and table, so that an off-by-one shows in the bytes
VALUES = {
    **{f"c{a}": float(a % 3 == 0) for a in range(BITS)},
    **{f"d{a}": float(a % 5 == 1) for a in range(BITS)},
    **{f"h{a}": float(0x1000 + a) for a in range(WORDS)},
    **{f"i{a}": float(0x8000 + 7 * a) for a in range(WORDS)},
}


server, ep = fixtures(TAGS, VALUES, UNIT)


def mbap(tid: int, pdu: bytes, unit: int = UNIT) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def u16(*values: int) -> bytes:
    return b"".join(struct.pack(">H", v) for v in values)


def packed(bits: list[int]) -> bytes:
    """Bits as the spec packs them: first one in the LSB of the first byte, zero-padded."""
    out = bytearray((len(bits) + 7) // 8)
    for i, b in enumerate(bits):
        out[i // 8] |= b << (i % 8)
    return bytes(out)


def coils(a: int, n: int) -> list[int]:
    return [int(VALUES[f"c{x}"]) for x in range(a, a + n)]


def inputs(a: int, n: int) -> list[int]:
    return [int(VALUES[f"d{x}"]) for x in range(a, a + n)]


def words(prefix: str, a: int, n: int) -> bytes:
    return u16(*(int(VALUES[f"{prefix}{x}"]) for x in range(a, a + n)))


def read(fc: int, address: int, n: int) -> bytes:
    return bytes((fc,)) + u16(address, n)


def exc(fc: int, code: int) -> bytes:
    return bytes((fc | 0x80, code))


def bit_answer(fc: int, bits: list[int]) -> bytes:
    data = packed(bits)
    return bytes((fc, len(data))) + data


def word_answer(fc: int, data: bytes) -> bytes:
    return bytes((fc, len(data))) + data


def write_coils(address: int, n: int, count: int | None = None, data: bytes | None = None) -> bytes:
    data = packed([1] * n) if data is None else data
    return b"\x0f" + u16(address, n) + bytes((len(data) if count is None else count,)) + data


def write_regs(address: int, n: int, count: int | None = None, data: bytes | None = None) -> bytes:
    data = u16(*range(n)) if data is None else data
    return b"\x10" + u16(address, n) + bytes((len(data) if count is None else count,)) + data


def read_write(ra: int, rn: int, wa: int, wn: int, count: int | None = None) -> bytes:
    data = u16(*range(wn))
    return b"\x17" + u16(ra, rn, wa, wn) + bytes((len(data) if count is None else count,)) + data


# case: (request PDU, the answer's PDU per the spec, how many tag writes are queued)
CASES: dict[str, tuple[bytes, bytes, int]] = {
    # FC01/02 read coils / discrete inputs: quantity 1..2000 (0x7D0)
    "fc01 2000 coils": (read(1, 0, 2000), bit_answer(1, coils(0, 2000)), 0),
    "fc01 1 coil": (read(1, 0, 1), bit_answer(1, coils(0, 1)), 0),
    "fc01 0 coils": (read(1, 0, 0), exc(1, 3), 0),
    "fc01 2001 coils": (read(1, 0, 2001), exc(1, 3), 0),
    "fc01 65535 coils": (read(1, 0, 0xFFFF), exc(1, 3), 0),
    "fc01 last coil": (read(1, 1999, 1), bit_answer(1, coils(1999, 1)), 0),
    "fc01 beyond the last coil": (read(1, 2000, 1), exc(1, 2), 0),
    "fc01 across the end": (read(1, 1999, 2), exc(1, 2), 0),
    "fc01 10 coils at 3": (read(1, 3, 10), bit_answer(1, coils(3, 10)), 0),
    "fc02 2000 inputs": (read(2, 0, 2000), bit_answer(2, inputs(0, 2000)), 0),
    "fc02 0 inputs": (read(2, 0, 0), exc(2, 3), 0),
    "fc02 2001 inputs": (read(2, 0, 2001), exc(2, 3), 0),
    "fc02 last input": (read(2, 1999, 1), bit_answer(2, inputs(1999, 1)), 0),
    "fc02 beyond the last input": (read(2, 2000, 1), exc(2, 2), 0),
    # FC03/04 read holding / input registers: quantity 1..125 (0x7D)
    "fc03 125 registers": (read(3, 0, 125), word_answer(3, words("h", 0, 125)), 0),
    "fc03 0 registers": (read(3, 0, 0), exc(3, 3), 0),
    "fc03 126 registers": (read(3, 0, 126), exc(3, 3), 0),
    "fc03 last register": (read(3, 124, 1), word_answer(3, words("h", 124, 1)), 0),
    "fc03 beyond the last register": (read(3, 125, 1), exc(3, 2), 0),
    "fc03 across the end": (read(3, 124, 2), exc(3, 2), 0),
    "fc03 address 0xFFFF": (read(3, 0xFFFF, 1), exc(3, 2), 0),
    "fc04 125 registers": (read(4, 0, 125), word_answer(4, words("i", 0, 125)), 0),
    "fc04 0 registers": (read(4, 0, 0), exc(4, 3), 0),
    "fc04 126 registers": (read(4, 0, 126), exc(4, 3), 0),
    "fc04 last register": (read(4, 124, 1), word_answer(4, words("i", 124, 1)), 0),
    "fc04 beyond the last register": (read(4, 125, 1), exc(4, 2), 0),
    "fc03 short PDU": (b"\x03\x00\x00\x00", exc(3, 3), 0),
    "fc03 long PDU": (b"\x03\x00\x00\x00\x01\x00", exc(3, 3), 0),
    # FC05 write single coil: value 0x0000 or 0xFF00, answer the echo
    "fc05 0x0000": (b"\x05\x00\x00\x00\x00", b"\x05\x00\x00\x00\x00", 1),
    "fc05 0xFF00": (b"\x05\x00\x00\xff\x00", b"\x05\x00\x00\xff\x00", 1),
    "fc05 0x0001": (b"\x05\x00\x00\x00\x01", exc(5, 3), 0),
    "fc05 0x00FF": (b"\x05\x00\x00\x00\xff", exc(5, 3), 0),
    "fc05 0xFFFF": (b"\x05\x00\x00\xff\xff", exc(5, 3), 0),
    "fc05 0x0100": (b"\x05\x00\x00\x01\x00", exc(5, 3), 0),
    "fc05 last coil": (b"\x05\x07\xcf\xff\x00", b"\x05\x07\xcf\xff\x00", 1),
    "fc05 beyond the last coil": (b"\x05\x07\xd0\xff\x00", exc(5, 2), 0),
    # FC06 write single register
    "fc06 last register": (b"\x06\x00\x7c\x12\x34", b"\x06\x00\x7c\x12\x34", 1),
    "fc06 beyond the last register": (b"\x06\x00\x7d\x12\x34", exc(6, 2), 0),
    "fc06 short PDU": (b"\x06\x00\x00\x00", exc(6, 3), 0),
    # FC0F write multiple coils: quantity 1..1968 (0x7B0), byte count = ceil(N / 8)
    "fc0f 1968 coils": (write_coils(0, 1968), b"\x0f" + u16(0, 1968), 1968),
    "fc0f 1 coil": (write_coils(0, 1), b"\x0f" + u16(0, 1), 1),
    "fc0f 0 coils": (write_coils(0, 0, data=b""), exc(0x0F, 3), 0),
    "fc0f 0 coils, 1 byte": (write_coils(0, 0, data=b"\x00"), exc(0x0F, 3), 0),
    "fc0f 1969 coils": (write_coils(0, 1969), exc(0x0F, 3), 0),
    "fc0f 9 coils, byte count 1": (write_coils(0, 9, count=1), exc(0x0F, 3), 0),
    "fc0f 8 coils, byte count 2": (write_coils(0, 8, data=b"\xff\x00"), exc(0x0F, 3), 0),
    "fc0f byte count beyond the data": (write_coils(0, 8, count=2), exc(0x0F, 3), 0),
    "fc0f last coil": (write_coils(1999, 1), b"\x0f" + u16(1999, 1), 1),
    "fc0f beyond the last coil": (write_coils(2000, 1), exc(0x0F, 2), 0),
    "fc0f across the end": (write_coils(1999, 2), exc(0x0F, 2), 0),
    # FC10 write multiple registers: quantity 1..123 (0x7B), byte count = 2N
    "fc10 123 registers": (write_regs(0, 123), b"\x10" + u16(0, 123), 123),
    "fc10 1 register": (write_regs(0, 1), b"\x10" + u16(0, 1), 1),
    "fc10 0 registers": (write_regs(0, 0, data=b""), exc(0x10, 3), 0),
    "fc10 124 registers": (write_regs(0, 124), exc(0x10, 3), 0),
    "fc10 2 registers, byte count 2": (write_regs(0, 2, data=u16(1)), exc(0x10, 3), 0),
    "fc10 1 register, byte count 4": (write_regs(0, 1, data=u16(1, 2)), exc(0x10, 3), 0),
    "fc10 byte count beyond the data": (write_regs(0, 2, count=6), exc(0x10, 3), 0),
    "fc10 last register": (write_regs(124, 1), b"\x10" + u16(124, 1), 1),
    "fc10 beyond the last register": (write_regs(125, 1), exc(0x10, 2), 0),
    "fc10 across the end": (write_regs(124, 2), exc(0x10, 2), 0),
    # FC16 mask write register: the echo
    "fc16 last register": (b"\x16\x00\x7c\x00\xf0\x00\x05", b"\x16\x00\x7c\x00\xf0\x00\x05", 1),
    "fc16 beyond the last register": (b"\x16\x00\x7d\x00\xf0\x00\x05", exc(0x16, 2), 0),
    "fc16 short PDU": (b"\x16\x00\x00\x00\xf0\x00", exc(0x16, 3), 0),
    # FC17 read/write multiple registers: read 1..125 (0x7D), write 1..121 (0x79), count 2N
    # (the write is queued for the cycle, so the read shows the image before it)
    "fc17 read 125, write 121": (
        read_write(0, 125, 0, 121),
        word_answer(0x17, words("h", 0, 125)),
        121,
    ),
    "fc17 read 0": (read_write(0, 0, 0, 1), exc(0x17, 3), 0),
    "fc17 read 126": (read_write(0, 126, 0, 1), exc(0x17, 3), 0),
    "fc17 write 0": (read_write(0, 1, 0, 0), exc(0x17, 3), 0),
    "fc17 write 122": (read_write(0, 1, 0, 122), exc(0x17, 3), 0),
    "fc17 byte count 2N + 1": (read_write(0, 1, 0, 1, count=3), exc(0x17, 3), 0),
    "fc17 last registers": (
        read_write(124, 1, 124, 1),
        word_answer(0x17, words("h", 124, 1)),
        1,
    ),
    "fc17 read beyond the map": (read_write(125, 1, 0, 1), exc(0x17, 2), 0),
    "fc17 write beyond the map": (read_write(0, 1, 125, 1), exc(0x17, 2), 0),
    # function codes the bench PLC does not have: 01 with the request's code | 0x80
    "fc41 (unassigned)": (b"\x41", exc(0x41, 1), 0),
    "fc41 with data": (b"\x41\x00\x00\x00\x01", exc(0x41, 1), 0),
    "fc09 (unassigned)": (b"\x09\x00\x00", exc(0x09, 1), 0),
    "fc14 read file record": (b"\x14\x07\x06\x00\x04\x00\x01\x00\x02", exc(0x14, 1), 0),
    "fc15 write file record": (
        b"\x15\x09\x06\x00\x04\x00\x07\x00\x01\x12\x34",
        exc(0x15, 1),
        0,
    ),
    "fc18 read FIFO queue": (b"\x18\x00\x00", exc(0x18, 1), 0),
    "fc64 (user-defined)": (b"\x64", exc(0x64, 1), 0),
    "fc7f (last public code)": (b"\x7f", exc(0x7F, 1), 0),
    # served function codes outside the datastore: their normal responses and limits
    "fc07 read exception status": (b"\x07", b"\x07\x00", 0),
    "fc07 with data": (b"\x07\x00", exc(0x07, 3), 0),
    "fc08 return query data": (b"\x08\x00\x00\x12\x34", b"\x08\x00\x00\x12\x34", 0),
    "fc08 clear counters": (b"\x08\x00\x0a\x00\x00", b"\x08\x00\x0a\x00\x00", 0),
    "fc08 sub-function 05 (reserved)": (b"\x08\x00\x05\x00\x00", exc(0x08, 1), 0),
    "fc08 sub-function 13 (reserved)": (b"\x08\x00\x13\x00\x00", exc(0x08, 1), 0),
    "fc08 sub-function 15 (reserved)": (b"\x08\x00\x15\x00\x00", exc(0x08, 1), 0),
    "fc08 no sub-function": (b"\x08\x00", exc(0x08, 3), 0),
    "fc08 bus message count, 2 words": (b"\x08\x00\x0b\x00\x00\x00\x00", exc(0x08, 3), 0),
    "fc0b with data": (b"\x0b\x00", exc(0x0B, 3), 0),
    "fc11 report server id": (
        b"\x11",
        b"\x11\x1d" + b"bench-server-BENCH-PLC-0.1.0" + b"\xff",
        0,
    ),
    # FC2B/0E read device identification: the spec's three mandatory basic objects
    "fc2b basic identification": (
        b"\x2b\x0e\x01\x00",
        b"\x2b\x0e\x01\x83\x00\x00\x03"
        + b"\x00\x0cbench-server"
        + b"\x01\x09BENCH-PLC"
        + b"\x02\x050.1.0",
        0,
    ),
    "fc2b vendor name alone": (
        b"\x2b\x0e\x04\x00",
        b"\x2b\x0e\x04\x83\x00\x00\x01\x00\x0cbench-server",
        0,
    ),
    "fc2b absent object": (b"\x2b\x0e\x04\x07", exc(0x2B, 2), 0),
    "fc2b read code 0": (b"\x2b\x0e\x00\x00", exc(0x2B, 3), 0),
    "fc2b read code 5": (b"\x2b\x0e\x05\x00", exc(0x2B, 3), 0),
    "fc2b short PDU": (b"\x2b\x0e\x01", exc(0x2B, 3), 0),
    "fc2b MEI type 0D (CANopen)": (b"\x2b\x0d\x00", exc(0x2B, 1), 0),
}


@pytest.mark.parametrize("case", CASES)
def test_answer_bytes_per_the_spec(ep: ModbusEndpoint, case: str) -> None:
    request, answer, queued = CASES[case]
    tid = 0x8000 + list(CASES).index(case)  # a different transaction id per case
    before = ep.status()["exceptions"]
    assert ask(ep.port, mbap(tid, request)) == mbap(tid, answer)
    assert len(ep.drain()) == queued  # a refused request never reaches the cycle
    refused = answer[0] & 0x80
    assert ep.status()["exceptions"] == before + (1 if refused else 0)


@pytest.mark.parametrize(
    "case", ["fc03 126 registers", "fc05 0x0001", "fc0f 1969 coils", "fc41 (unassigned)"]
)
def test_another_unit_gets_0x0b_before_the_checks(ep: ModbusEndpoint, case: str) -> None:
    """No unit behind the gateway answered, so there is no 01/03 to give."""
    request = CASES[case][0]
    assert ask(ep.port, mbap(0x0B0B, request, unit=7)) == mbap(0x0B0B, exc(request[0], 0x0B), 7)
    assert ep.drain() == []


def test_a_refusal_leaves_the_connection_serving(ep: ModbusEndpoint) -> None:
    """Several requests on one connection, refusals between them, answered in order."""
    frames = [
        mbap(1, read(3, 0, 0)),
        mbap(2, b"\x41"),
        mbap(3, read(3, 0, 2)),
        mbap(4, b"\x05\x00\x00\x00\x01"),
        mbap(5, read(4, 124, 1)),
    ]
    answers = [
        mbap(1, exc(3, 3)),
        mbap(2, exc(0x41, 1)),
        mbap(3, word_answer(3, words("h", 0, 2))),
        mbap(4, exc(5, 3)),
        mbap(5, word_answer(4, words("i", 124, 1))),
    ]
    with socket.create_connection(("127.0.0.1", ep.port), timeout=5.0) as s:
        for frame, answer in zip(frames, answers, strict=True):
            s.sendall(frame)
            got = b""
            while len(got) < len(answer):
                chunk = s.recv(4096)
                assert chunk, "connection closed"
                got += chunk
            assert got == answer
    assert ep.drain() == []
