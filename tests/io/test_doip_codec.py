"""The DoIP codec (sans-I/O): generic header checks in the standard's order, exact bytes."""

from __future__ import annotations

import pytest

from bench_server.io import doip
from bench_server.io.doip import Received, Refused, StreamDecoder


def msg(ptype: int, payload: bytes = b"", version: int = 2) -> bytes:
    return doip.message(version, ptype, payload)


def test_the_generic_header_is_version_inverse_type_length() -> None:
    assert msg(0x8001, b"\x0e\x00\x07\xe1\x3e\x00") == bytes.fromhex("02fd8001000000060e0007e13e00")
    assert msg(0x0000, b"\x04") == bytes.fromhex("02fd00000000000104")


def test_a_stream_gives_whole_messages_however_it_is_split() -> None:
    data = msg(0x0007) + msg(0x8001, b"\x0e\x00\x07\xe1\x22\xf1\x90") + msg(0x0008, b"\x0e\x00")
    for cut in range(1, len(data)):
        dec = StreamDecoder(2, 4099)
        got = dec.feed(data[:cut], 1000) + dec.feed(data[cut:], 1000)
        assert got == [
            Received(0x0007, b""),
            Received(0x8001, b"\x0e\x00\x07\xe1\x22\xf1\x90"),
            Received(0x0008, b"\x0e\x00"),
        ]


@pytest.mark.parametrize(
    ("head", "code"),
    [
        (bytes.fromhex("02fe000500000007"), 0x00),  # inverse wrong
        (bytes.fromhex("03fc000500000007"), 0x00),  # another version than the entity's
        (bytes.fromhex("ff00000500000007"), 0x00),  # the default version: only vehicle id
        (bytes.fromhex("02fd123400000000"), 0x01),  # unknown payload type
        (bytes.fromhex("02fd000100000000"), 0x01),  # vehicle identification is UDP only
        (bytes.fromhex("02fd800100001004"), 0x02),  # 4100 > 4099 bytes
        (bytes.fromhex("02fd8001000003e9"), 0x03),  # 1001 > the 1000 bytes free
        (bytes.fromhex("02fd000500000008"), 0x04),  # routing activation: 7 or 11
        (bytes.fromhex("02fd800100000004"), 0x04),  # a diagnostic message without data
        (bytes.fromhex("02fd000800000003"), 0x04),  # alive check response: 2
    ],
)
def test_each_header_check_gives_its_nack(head: bytes, code: int) -> None:
    assert doip.header_nack(head, 2, doip.TCP_TYPES, 4099, 1000) == code


def test_a_message_too_large_is_discarded_and_the_stream_goes_on() -> None:
    dec = StreamDecoder(2, 16)
    big = msg(0x8001, b"\x0e\x00\x07\xe1" + bytes(40))
    got = dec.feed(big[:20], 1000) + dec.feed(big[20:] + msg(0x0007), 1000)
    assert got == [Refused(0x02), Received(0x0007, b"")]
    assert not dec.closed


def test_unknown_type_and_out_of_memory_are_discarded() -> None:
    dec = StreamDecoder(2, 4099)
    got = dec.feed(msg(0x1234, b"abc") + msg(0x8001, bytes(20)) + msg(0x0007), 10)
    assert got == [Refused(0x01), Refused(0x03), Received(0x0007, b"")]


@pytest.mark.parametrize("code", [0x00, 0x04])
def test_pattern_and_length_errors_close_the_stream(code: int) -> None:
    bad = bytes.fromhex("02fe000700000000") if code == 0 else msg(0x0008, b"\x0e")
    dec = StreamDecoder(2, 4099)
    assert dec.feed(bad + msg(0x0007), 1000) == [Refused(code)]
    assert dec.closed
    assert Refused(code).close
    assert dec.feed(msg(0x0007), 1000) == []


def test_a_datagram_is_one_message() -> None:
    assert doip.check_datagram(bytes.fromhex("ff00000100000000"), 2, 4099) == Received(1, b"")
    assert doip.check_datagram(msg(0x0003, b"WDD2050001A000001"), 2, 4099) == Received(
        3, b"WDD2050001A000001"
    )
    assert doip.check_datagram(msg(0x0001) + b"x", 2, 4099) == Refused(0x04)
    assert doip.check_datagram(msg(0x0005, bytes(7)), 2, 4099) == Refused(0x01)  # TCP only
    assert doip.check_datagram(b"\x02\xfd", 2, 4099) is None


def test_payload_layouts() -> None:
    vid = doip.vehicle_identification("WDD2050001A000001", 0x07E1, bytes(6), b"\x01" * 6)
    assert vid == b"WDD2050001A000001" + bytes.fromhex("07e10000000000000101010101010000")
    assert doip.routing_response(0x0E00, 0x07E1, 0x10) == bytes.fromhex("0e0007e11000000000")
    assert doip.routing_request(bytes.fromhex("0e00000000000012345678")) == (
        0x0E00, 0, 0x12345678
    )  # fmt: skip
    assert doip.routing_request(bytes.fromhex("0e000100000000")) == (0x0E00, 1, None)
    assert doip.diagnostic_ack(0x07E1, 0x0E00, 0x03) == bytes.fromhex("07e10e0003")
    assert doip.entity_status(4, 1, 4099) == bytes.fromhex("01040100001003")
