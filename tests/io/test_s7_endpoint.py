"""The S7 endpoint without a socket: jobs in, answers out, against a hand-fed image."""

from __future__ import annotations

import struct

from bench_server.config.plc import load_tag_map
from bench_server.core.image import ProcessImage
from bench_server.io import s7_pdu as pdu
from bench_server.io.s7_endpoint import OVERLAY_CYCLES, S7Endpoint


def item(word_len: int, count: int, db: int, bit_address: int) -> bytes:
    return struct.pack(">BBBBHHB", 0x12, 0x0A, 0x10, word_len, count, db, 0x84) + (
        bit_address.to_bytes(3, "big")
    )


def read_db1_byte0(ep: S7Endpoint) -> int:
    answer = ep.answer(pdu.READ, 1, bytes((pdu.READ, 1)) + item(0x02, 1, 1, 0), b"")
    assert answer[14:18] == b"\xff\x04\x00\x08"  # FF, bytes, 8 bits
    return answer[18]


def write_bit(ep: S7Endpoint, bit: int, on: bool) -> int:
    params = bytes((pdu.WRITE, 1)) + item(0x01, 1, 1, bit)
    answer = ep.answer(pdu.WRITE, 2, params, bytes((0, 0x03, 0, 1, int(on))))
    return answer[-1]


def test_a_taken_write_reads_back_at_once_until_a_cycle_shows_it() -> None:
    image = ProcessImage(load_tag_map())
    values = image.values() | {"power_on": 1.0, "pump_on": 1.0}
    ep = S7Endpoint(image, "127.0.0.1", 0)
    ep.publish(values)
    assert read_db1_byte0(ep) == 0b11
    assert write_bit(ep, 0, False) == 0xFF  # power_on off: taken, not yet drained
    assert read_db1_byte0(ep) == 0b10  # a client's next read-modify-write sees it
    assert ep.drain() == [("power_on", 0.0)]
    ep.publish(values)  # a cycle that had not applied it yet (a late one)
    assert read_db1_byte0(ep) == 0b10
    ep.publish(values | {"power_on": 0.0})  # the cycle that applied it
    assert read_db1_byte0(ep) == 0b10
    ep.publish(values)  # from now on the cycle's values alone (another client set it again)
    assert read_db1_byte0(ep) == 0b11


def test_a_write_the_cycles_never_show_is_laid_over_for_a_bounded_time() -> None:
    image = ProcessImage(load_tag_map())
    values = image.values() | {"pump_on": 1.0}
    ep = S7Endpoint(image, "127.0.0.1", 0)
    ep.publish(values)
    assert write_bit(ep, 1, False) == 0xFF
    ep.drain()
    for _ in range(OVERLAY_CYCLES - 1):
        ep.publish(values)
    assert read_db1_byte0(ep) == 0b00
    ep.publish(values)
    assert read_db1_byte0(ep) == 0b10


def test_a_refused_write_is_neither_queued_nor_laid_over() -> None:
    image = ProcessImage(load_tag_map())
    ep = S7Endpoint(image, "127.0.0.1", 0)
    params = bytes((pdu.WRITE, 1)) + item(0x02, 4, 1, 4 * 8)  # DBD4, output speed set point
    data = bytes((0, 0x04, 0, 32)) + struct.pack(">f", 900.0)  # above its 600 max
    assert ep.answer(pdu.WRITE, 3, params, data)[-1] == 0x03
    assert ep.drain() == []
    read = ep.answer(pdu.READ, 4, bytes((pdu.READ, 1)) + item(0x02, 4, 1, 4 * 8), b"")
    assert read[18:22] == struct.pack(">f", 0.0)
    assert ep.status()["refused"] == {"0x03": 1}
