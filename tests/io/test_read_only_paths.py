"""Writes to read-only tags by every path, next to the writable tag on the same path.

* the process image (what the Modbus endpoint validates against): 02 for a read-only coil or
  holding register and for every input / discrete input, the decoded value for a writable one;
* OPC UA, asyncua's client on loopback: ``BadUserAccessDenied`` for a read-only node, Good for
  a writable one (queued for the cycle);
* the ZeroMQ control socket through the server's cycle: ``set_param`` of an actual value is an
  error reply and changes nothing, of a PLC command it is applied.

Modbus on the wire is in ``test_modbus_refusals.py``.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import pytest
import zmq
import zmq.asyncio
from asyncua import Client, ua

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.plc import load_tag_map
from bench_server.core.image import DType, ProcessImage, Table, Tag
from bench_server.io.control import ControlServer
from bench_server.io.opcua_endpoint import OpcUaEndpoint
from bench_server.plc.program import INPUT_NAMES, VALUE_NAMES
from tests.helpers.bench import HandBench
from tests.test_app import TwinPlant

ILLEGAL_ADDRESS = 0x02
TAGS = [
    Tag("drives_enable", Table.COIL, 0, DType.BOOL, writable=True),
    Tag("ready_mirror", Table.COIL, 1, DType.BOOL),
    Tag("ready", Table.DISCRETE_INPUT, 0, DType.BOOL),
    Tag("heartbeat", Table.HOLDING, 0, DType.UINT16, writable=True),
    Tag("mode_mirror", Table.HOLDING, 1, DType.UINT16),
    Tag("output_speed_set_rad_s", Table.HOLDING, 2, DType.FLOAT32, writable=True, maximum=600.0),
    Tag("w_out_rad_s", Table.HOLDING, 4, DType.FLOAT32),
    Tag("mode", Table.INPUT, 0, DType.UINT16),
]


@pytest.mark.parametrize(
    ("table", "address", "words", "expected"),
    [
        (Table.COIL, 0, [1], [("drives_enable", 1.0)]),
        (Table.COIL, 1, [1], ILLEGAL_ADDRESS),
        (Table.COIL, 0, [1, 1], ILLEGAL_ADDRESS),  # the writable coil and the read-only one
        (Table.DISCRETE_INPUT, 0, [1], ILLEGAL_ADDRESS),
        (Table.HOLDING, 0, [7], [("heartbeat", 7.0)]),
        (Table.HOLDING, 1, [7], ILLEGAL_ADDRESS),
        (Table.HOLDING, 2, [0x42C8, 0x0000], [("output_speed_set_rad_s", 100.0)]),
        (Table.HOLDING, 4, [0x42C8, 0x0000], ILLEGAL_ADDRESS),  # a read-only float32
        (Table.HOLDING, 0, [7, 7], ILLEGAL_ADDRESS),  # all or nothing
        (Table.INPUT, 0, [1], ILLEGAL_ADDRESS),
    ],
)
def test_process_image_write_check(
    table: Table, address: int, words: list[int], expected: object
) -> None:
    img = ProcessImage(TAGS)
    img.publish("mode_mirror", 2)
    assert img.check_write(table, address, words) == expected
    assert img.value("mode_mirror") == 2.0  # a check never writes the image
    assert img.value("heartbeat") == 0.0


@pytest.mark.parametrize("table", [Table.INPUT, Table.DISCRETE_INPUT])
def test_an_input_table_tag_cannot_be_made_writable(table: Table) -> None:
    with pytest.raises(ValueError, match="read-only in Modbus"):
        Tag("x", table, 0, DType.UINT16 if table == Table.INPUT else DType.BOOL, writable=True)


def test_opcua_write_to_a_read_only_node_is_refused_and_the_writable_one_written() -> None:
    async def scenario() -> dict[str, Any]:
        img = ProcessImage(TAGS)
        img.publish("mode_mirror", 2)
        img.publish("w_out_rad_s", 50.0)
        ep = OpcUaEndpoint(img, "opc.tcp://127.0.0.1:0", push_interval_s=0.05)
        await ep.start()
        out: dict[str, Any] = {"codes": {}}
        try:
            async with Client(f"opc.tcp://127.0.0.1:{ep.port}", timeout=10) as cl:
                ns = await cl.get_namespace_index(ep.namespace_uri)
                writes = {
                    "mode_mirror": ua.Variant(3, ua.VariantType.UInt16),
                    "ready_mirror": ua.Variant(True, ua.VariantType.Boolean),
                    "w_out_rad_s": ua.Variant(60.0, ua.VariantType.Float),
                    "mode": ua.Variant(3, ua.VariantType.UInt16),
                    "ready": ua.Variant(False, ua.VariantType.Boolean),
                    "heartbeat": ua.Variant(9, ua.VariantType.UInt16),
                    "drives_enable": ua.Variant(True, ua.VariantType.Boolean),
                    "output_speed_set_rad_s": ua.Variant(120.0, ua.VariantType.Float),
                }
                for name, variant in writes.items():
                    node = cl.get_node(ua.NodeId(name, ns))
                    try:
                        await node.write_attribute(ua.AttributeIds.Value, ua.DataValue(variant))
                        out["codes"][name] = ua.StatusCodes.Good
                    except ua.UaStatusCodeError as err:
                        out["codes"][name] = err.code
                out["mode_mirror"] = await cl.get_node(ua.NodeId("mode_mirror", ns)).read_value()
                out["w_out"] = await cl.get_node(ua.NodeId("w_out_rad_s", ns)).read_value()
        finally:
            out["inbox"] = ep.drain()
            out["status"] = ep.status()
            await ep.close()
        return out

    res = asyncio.run(scenario())
    denied = ua.StatusCodes.BadUserAccessDenied
    assert res["codes"] == {
        "mode_mirror": denied,
        "ready_mirror": denied,
        "w_out_rad_s": denied,
        "mode": denied,
        "ready": denied,
        "heartbeat": ua.StatusCodes.Good,
        "drives_enable": ua.StatusCodes.Good,
        "output_speed_set_rad_s": ua.StatusCodes.Good,
    }
    assert (res["mode_mirror"], res["w_out"]) == (2, 50.0)  # the refused nodes kept their value
    assert res["inbox"] == [
        ("heartbeat", 9.0),
        ("drives_enable", 1.0),
        ("output_speed_set_rad_s", 120.0),
    ]
    assert (res["status"]["writes"], res["status"]["refused"]) == (3, 5)


@pytest.fixture(scope="module")
def bench_params():
    return load_bench_params(load_config())


def test_zmq_set_param_of_an_actual_value_is_an_error_and_of_a_command_applied(
    bench_params: Any,
) -> None:
    server = HandBench(load_config(), bench_params, TwinPlant([]))
    read_only = [f"plc.{n}" for n in VALUE_NAMES]
    assert "plc.heartbeat" not in read_only
    assert "heartbeat" in INPUT_NAMES
    mode_before, fault_before = server.station.plc.mode, server.station.plc.fault
    replies = asyncio.run(_ask(server, [(name, 3) for name in [*read_only, "plc.heartbeat"]]))
    for name, reply in zip(read_only, replies[:-1], strict=True):
        assert reply["ok"] is False, name
        assert repr(name) in reply["error"]
    assert (server.station.plc.mode, server.station.plc.fault) == (mode_before, fault_before)
    assert replies[-1]["ok"] is True
    assert replies[-1]["result"]["plc"]["commands"]["heartbeat"] == 3
    assert server.station.plc_in.heartbeat == 3


def test_zmq_set_param_refuses_what_the_fieldbus_refuses_naming_the_range(
    bench_params: Any,
) -> None:
    """The tag map's ranges (and a uint16's) hold for the control socket as for Modbus."""
    server = HandBench(load_config(), bench_params, TwinPlant([]))
    tags = {t.name: t for t in load_tag_map()}
    speed, torque = tags["output_speed_set_rad_s"], tags["input_torque_set_nm"]
    assert (speed.minimum, speed.maximum, torque.minimum, torque.maximum) == (0, 600, -400, 400)
    assert tags["heartbeat"].dtype == DType.UINT16
    before = dict(vars(server.station.plc_in))
    bad = [
        ("output_speed_rad_s", 5000.0, "output_speed_rad_s needs a number in [0, 600] rad/s"),
        ("input_torque_nm", 1e6, "input_torque_nm needs a number in [-400, 400] N*m"),
        (
            "plc.input_torque_set_nm",
            -401.0,
            "plc.input_torque_set_nm needs a number in [-400, 400]",
        ),
        ("plc.heartbeat", -5, "plc.heartbeat needs an integer in [0, 65535]"),
        ("plc.heartbeat", 70000, "plc.heartbeat needs an integer in [0, 65535]"),
        ("plc.heartbeat", 2.5, "plc.heartbeat needs an integer in [0, 65535]"),
        ("pressure_bar.K81", 17.0, "pressure_bar.K81 needs a number in [0, 16] bar"),
    ]
    good = [("output_speed_rad_s", 600.0), ("input_torque_nm", -400.0), ("plc.heartbeat", 65535)]
    replies = asyncio.run(_ask(server, [(n, v) for n, v, _ in bad] + good))
    for (name, value, why), reply in zip(bad, replies, strict=False):
        assert reply["ok"] is False, (name, value)
        assert reply["error"].startswith(why), reply["error"]
    assert all(r["ok"] for r in replies[len(bad) :])
    after = dict(vars(server.station.plc_in))
    assert after == {
        **before,
        "output_speed_set_rad_s": 600.0,
        "input_torque_set_nm": -400.0,
        "heartbeat": 65535,
    }


async def _ask(server: HandBench, writes: list[tuple[str, Any]]) -> list[dict[str, Any]]:
    """Send ``set_param`` requests over a real control socket; the cycle applies them."""
    ctl = ControlServer("tcp://127.0.0.1:*", server.control.handle)
    serving = asyncio.create_task(ctl.serve())
    stop = asyncio.Event()

    async def cycles() -> None:  # the cycle, run whenever a request waits for it
        k = 0
        while not stop.is_set():
            if server.control.inbox._queue:
                server.cycle(k)
                k += 1
            await asyncio.sleep(0.001)

    cycling = asyncio.create_task(cycles())
    client = zmq.asyncio.Context.instance().socket(zmq.REQ)
    client.setsockopt(zmq.LINGER, 0)
    client.connect(ctl.endpoint)
    replies = []
    try:
        for name, value in writes:
            await client.send(
                json.dumps({"cmd": "set_param", "name": name, "value": value}).encode()
            )
            replies.append(json.loads(await asyncio.wait_for(client.recv(), 10)))
    finally:
        client.close(0)
        stop.set()
        serving.cancel()
        await asyncio.gather(cycling, serving, return_exceptions=True)
        ctl.close()
    return replies
