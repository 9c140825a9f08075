"""Modbus/TCP refusals, both sides, in exact bytes on a raw socket.

Every function code the server answers, to the configured unit id (served) and to other unit
ids (exception 0x0B, nothing queued); writes to read-only coils and holding registers
(exception 02, nothing queued) next to the writable tag of the same table (queued).  The
expected frames are built from the Modbus application protocol spec (V1.1b3): a normal
response per function code, an exception response ``fc | 0x80, code``, the MBAP header
echoing transaction id, protocol 0 and unit id.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

import pytest

from bench_server.core.image import DType, Table, Tag
from tests.helpers.modbus_thread import ask, fixtures

if TYPE_CHECKING:
    from bench_server.io.modbus_endpoint import ModbusEndpoint

UNIT = 17  # not pymodbus' or our default 1: the check must use the configured id
OTHER_UNITS = (1, 18)  # the default id and a neighbour of the configured one
GATEWAY_TARGET_FAILED = 0x0B
ILLEGAL_ADDRESS = 0x02

TAGS = [
    Tag("drives", Table.COIL, 0, DType.BOOL, writable=True),
    Tag("ro_coil", Table.COIL, 1, DType.BOOL),
    Tag("ready", Table.DISCRETE_INPUT, 0, DType.BOOL),
    Tag("sp", Table.HOLDING, 0, DType.UINT16, writable=True),
    Tag("ro_reg", Table.HOLDING, 1, DType.UINT16),
    Tag("w", Table.INPUT, 0, DType.UINT16),
]
IMAGE = {"drives": 0, "ro_coil": 1, "ready": 1, "sp": 0x0102, "ro_reg": 0xBEEF, "w": 0x1234}


server, ep = fixtures(TAGS, IMAGE, UNIT)


def mbap(tid: int, unit: int, pdu: bytes) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def exception(fc: int, code: int) -> bytes:
    return bytes((fc | 0x80, code))


# (request PDU, normal response PDU per the spec, what the cycle is handed)
SERVED = {
    "fc01 read coils": (b"\x01\x00\x00\x00\x02", b"\x01\x01\x02", []),  # drives 0, ro_coil 1
    "fc02 read discrete inputs": (b"\x02\x00\x00\x00\x01", b"\x02\x01\x01", []),
    "fc03 read holding": (b"\x03\x00\x00\x00\x02", b"\x03\x04\x01\x02\xbe\xef", []),
    "fc04 read input": (b"\x04\x00\x00\x00\x01", b"\x04\x02\x12\x34", []),
    # single writes: the normal response is the echo of the request
    "fc05 write coil": (b"\x05\x00\x00\xff\x00", b"\x05\x00\x00\xff\x00", [("drives", 1.0)]),
    "fc06 write register": (b"\x06\x00\x00\x00\x07", b"\x06\x00\x00\x00\x07", [("sp", 7.0)]),
    "fc15 write coils": (
        b"\x0f\x00\x00\x00\x01\x01\x01",
        b"\x0f\x00\x00\x00\x01",
        [("drives", 1.0)],
    ),
    "fc16 write registers": (
        b"\x10\x00\x00\x00\x01\x02\x00\x09",
        b"\x10\x00\x00\x00\x01",
        [("sp", 9.0)],
    ),
    # mask write: (0x0102 AND 0x00F0) OR (0x0005 AND NOT 0x00F0) = 0x0005; echo of the request
    "fc22 mask write": (
        b"\x16\x00\x00\x00\xf0\x00\x05",
        b"\x16\x00\x00\x00\xf0\x00\x05",
        [("sp", 5.0)],
    ),
    # read/write: the write is queued for the cycle, so the read shows the image before it
    "fc23 read/write": (
        b"\x17\x00\x00\x00\x02\x00\x00\x00\x01\x02\x00\x0a",
        b"\x17\x04\x01\x02\xbe\xef",
        [("sp", 10.0)],
    ),
    # answered by pymodbus itself (no datastore): exception status 0, diagnostics 00 echo
    "fc07 read exception status": (b"\x07", b"\x07\x00", []),
    "fc08 return query data": (b"\x08\x00\x00\x12\x34", b"\x08\x00\x00\x12\x34", []),
}
# further function codes pymodbus answers without the datastore (refused for other units)
PYMODBUS_ONLY = {
    "fc11 comm event counter": b"\x0b",
    "fc12 comm event log": b"\x0c",
    "fc17 report server id": b"\x11",
    "fc24 read fifo": b"\x18\x00\x00",
    "fc43 device identification": b"\x2b\x0e\x01\x00",
}


@pytest.mark.parametrize("case", SERVED)
def test_the_configured_unit_id_is_served(ep: ModbusEndpoint, case: str) -> None:
    request, response, queued = SERVED[case]
    assert ask(ep.port, mbap(0x0A01, UNIT, request)) == mbap(0x0A01, UNIT, response)
    assert ep.drain() == queued


@pytest.mark.parametrize("unit", OTHER_UNITS)
@pytest.mark.parametrize("case", [*SERVED, *PYMODBUS_ONLY])
def test_another_unit_id_gets_0x0b_and_nothing_is_written(
    ep: ModbusEndpoint, case: str, unit: int
) -> None:
    request = SERVED[case][0] if case in SERVED else PYMODBUS_ONLY[case]
    before = ep.status()
    reply = ask(ep.port, mbap(0x0B02, unit, request))
    assert reply == mbap(0x0B02, unit, exception(request[0], GATEWAY_TARGET_FAILED))
    assert ep.drain() == []  # a refused write never reaches the cycle
    assert ep.status()["exceptions"] == before["exceptions"] + 1
    assert ep.status()["writes"] == before["writes"]


@pytest.mark.parametrize("case", ["fc03 read holding", "fc06 write register"])
def test_unit_id_0_addresses_the_server_itself(ep: ModbusEndpoint, case: str) -> None:
    """Modbus/TCP implementation guide: unit id 0 talks to the TCP device directly."""
    request, response, queued = SERVED[case]
    assert ask(ep.port, mbap(0x0D05, 0, request)) == mbap(0x0D05, 0, response)
    assert ep.drain() == queued


# writes that touch a read-only coil or holding register: 02, nothing queued (the writable
# tag next to it in the same table is written by the same function code in SERVED above)
READ_ONLY_WRITES = {
    "fc05 read-only coil": b"\x05\x00\x01\xff\x00",
    "fc15 writable and read-only coil": b"\x0f\x00\x00\x00\x02\x01\x03",
    "fc06 read-only register": b"\x06\x00\x01\x00\x07",
    "fc16 read-only register": b"\x10\x00\x01\x00\x01\x02\x00\x07",
    "fc16 writable and read-only register": b"\x10\x00\x00\x00\x02\x04\x00\x07\x00\x07",
    "fc22 read-only register": b"\x16\x00\x01\x00\xf0\x00\x05",
    "fc23 read-only register": b"\x17\x00\x00\x00\x01\x00\x01\x00\x01\x02\x00\x07",
}


@pytest.mark.parametrize("case", READ_ONLY_WRITES)
def test_writes_to_read_only_tags_get_02_and_are_not_applied(ep: ModbusEndpoint, case: str) -> None:
    request = READ_ONLY_WRITES[case]
    reply = ask(ep.port, mbap(0x0C03, UNIT, request))
    assert reply == mbap(0x0C03, UNIT, exception(request[0], ILLEGAL_ADDRESS))
    assert ep.drain() == []
    read = ask(ep.port, mbap(0x0C04, UNIT, b"\x03\x00\x00\x00\x02"))
    assert read == mbap(0x0C04, UNIT, b"\x03\x04\x01\x02\xbe\xef")  # the image is unchanged
