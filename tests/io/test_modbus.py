"""Modbus/TCP endpoint with pymodbus' real client on loopback: reads, writes, exception codes."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymodbus.client import AsyncModbusTcpClient

from bench_server.core.image import DType, ProcessImage, Table, Tag
from bench_server.io.modbus_endpoint import ModbusEndpoint

TAGS = [
    Tag("w_out", Table.INPUT, 0, DType.FLOAT32),
    Tag("w_out_le", Table.INPUT, 2, DType.FLOAT32, word_order="little"),
    Tag("status", Table.INPUT, 4, DType.UINT16),
    Tag("speed_sp", Table.HOLDING, 0, DType.FLOAT32, writable=True, minimum=0.0, maximum=600.0),
    Tag(
        "torque_sp",
        Table.HOLDING,
        2,
        DType.INT16,
        scale=0.1,
        writable=True,
        minimum=-400.0,
        maximum=400.0,
    ),
    Tag("mode", Table.HOLDING, 3, DType.UINT16),
    Tag("drives", Table.COIL, 0, DType.BOOL, writable=True),
    Tag("ready", Table.DISCRETE_INPUT, 0, DType.BOOL),
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def scenario(one_based: bool = False) -> dict:
    img = ProcessImage(TAGS)
    img.publish("w_out", 123.5)
    img.publish("w_out_le", 123.5)
    img.publish("status", 0x0203)
    img.publish("ready", 1)
    port = free_port()
    ep = ModbusEndpoint(img, port=port, one_based=one_based)
    await ep.start()
    off = 1 if one_based else 0
    out: dict = {}
    c = AsyncModbusTcpClient("127.0.0.1", port=port)
    await c.connect()
    try:
        r = await c.read_input_registers(0 + off, count=5, device_id=1)
        out["inputs"] = r.registers
        out["w_out"] = c.convert_from_registers(
            r.registers[0:2], c.DATATYPE.FLOAT32, word_order="big"
        )
        out["w_out_le"] = c.convert_from_registers(
            r.registers[2:4], c.DATATYPE.FLOAT32, word_order="little"
        )
        out["ready"] = (await c.read_discrete_inputs(0 + off, count=1, device_id=1)).bits[0]
        regs = c.convert_to_registers(250.0, c.DATATYPE.FLOAT32, word_order="big")
        out["write_ok"] = not (await c.write_registers(0 + off, regs, device_id=1)).isError()
        out["write_int16"] = not (
            await c.write_register(2 + off, (-1205) & 0xFFFF, device_id=1)
        ).isError()
        bad = c.convert_to_registers(601.0, c.DATATYPE.FLOAT32, word_order="big")
        out["exc_range"] = (await c.write_registers(0 + off, bad, device_id=1)).exception_code
        out["exc_readonly"] = (await c.write_register(3 + off, 1, device_id=1)).exception_code
        out["exc_split"] = (await c.write_register(1 + off, 1, device_id=1)).exception_code
        out["exc_input"] = (
            await c.read_input_registers(10 + off, count=1, device_id=1)
        ).exception_code
        out["coil_ok"] = not (await c.write_coil(0 + off, True, device_id=1)).isError()
        out["exc_unit"] = (
            await c.read_input_registers(0 + off, count=1, device_id=7)
        ).exception_code
        out["inbox"] = ep.drain()
        out["status"] = ep.status()
    finally:
        c.close()
        await ep.close()
    return out


def test_reads_writes_and_exception_codes() -> None:
    out = asyncio.run(scenario())
    assert out["w_out"] == pytest.approx(123.5)
    assert out["w_out_le"] == pytest.approx(123.5)  # little word order round trip
    assert out["inputs"][0:2] == list(reversed(out["inputs"][2:4]))
    assert out["inputs"][4] == 0x0203
    assert out["ready"] is True
    assert out["write_ok"]
    assert out["write_int16"]
    assert out["coil_ok"]
    assert out["exc_range"] == 0x03  # out of range: refused, not applied
    assert out["exc_readonly"] == 0x02
    assert out["exc_split"] == 0x02
    assert out["exc_input"] == 0x02
    assert out["exc_unit"] == 0x0B
    assert out["inbox"] == [
        ("speed_sp", 250.0),
        ("torque_sp", pytest.approx(-120.5)),
        ("drives", 1.0),
    ]
    assert out["status"]["exceptions"] == 5


def test_one_based_addressing() -> None:
    out = asyncio.run(scenario(one_based=True))
    assert out["w_out"] == pytest.approx(123.5)
    assert out["inbox"][0] == ("speed_sp", 250.0)
