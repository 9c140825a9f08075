"""Modbus/TCP bad input: garbage, truncated MBAP, over-limit quantities, idle and many clients."""

from __future__ import annotations

import socket
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench_server.core.image import DType, Table, Tag
from tests.helpers.modbus_thread import ModbusThread

TAGS = [
    Tag("w_out", Table.INPUT, 0, DType.FLOAT32),
    Tag("sp", Table.HOLDING, 0, DType.UINT16, writable=True),
]


@pytest.fixture(scope="module")
def server():
    srv = ModbusThread(TAGS)
    yield srv
    srv.stop()


def mbap(tid: int, pdu: bytes, unit: int = 1) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def ask(port: int, frame: bytes, timeout: float = 2.0) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(frame)
        try:
            return s.recv(512)
        except (TimeoutError, ConnectionResetError):
            return b""


def healthy(port: int) -> bool:
    reply = ask(port, mbap(7, b"\x04\x00\x00\x00\x02"))
    return len(reply) == 7 + 2 + 4 and reply[7] == 0x04


@pytest.mark.parametrize(
    ("pdu", "answer"),
    [
        (b"\x03\x00\x00\x00\x7e", b"\x83\x03"),  # 126 registers: over the limit of 125
        (b"\x01\x00\x00\x07\xd1", b"\x81\x03"),  # 2001 coils: over the limit of 2000
        (b"\x41", b"\xc1\x01"),  # unknown function code
    ],
)
def test_out_of_limit_requests_get_the_spec_exception(
    server: ModbusThread, pdu: bytes, answer: bytes
) -> None:
    """The spec (V1.1b3): function code | 0x80; 03 for a quantity over the limit, 01 unknown.

    (pymodbus 3.16's own decoder answered all three with function byte 0x80, exception 01.)
    """
    assert ask(server.port, mbap(1, pdu)) == mbap(1, answer)
    assert healthy(server.port)


@pytest.mark.parametrize(
    "frame",
    [
        b"\x00\x01\x00",  # truncated MBAP
        b"\x00\x01\x00\x00\x00\x06",  # MBAP without unit and PDU
        b"\x00\x01\x00\x05\x00\x06\x01\x03\x00\x00\x00\x01",  # wrong protocol id
        b"\x00\x01\x00\x00\xff\xff\x01\x03",  # length far beyond the data
        bytes(range(256)),  # garbage
    ],
)
def test_garbage_never_stops_the_server(server: ModbusThread, frame: bytes) -> None:
    ask(server.port, frame, timeout=0.5)
    assert healthy(server.port)


def test_idle_clients_and_100_connections(server: ModbusThread) -> None:
    idle = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(100)]
    try:
        assert healthy(server.port)  # 100 silent connections do not block service
    finally:
        for s in idle:
            s.close()
    assert healthy(server.port)


@settings(max_examples=60, deadline=None)
@given(payload=st.binary(min_size=0, max_size=300))
def test_random_payloads_then_a_good_request(server: ModbusThread, payload: bytes) -> None:
    ask(server.port, payload, timeout=0.2)
    assert healthy(server.port)
