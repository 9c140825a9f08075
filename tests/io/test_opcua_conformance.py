"""OPC UA as a strict client sees it: browse paths in the server's namespace, analog items
with their engineering units (UNECE codes) and ranges from the tag map."""

from __future__ import annotations

import asyncio
from typing import Any

from asyncua import Client, ua

from bench_server.config.plc import load_tag_map
from bench_server.core.image import ProcessImage
from bench_server.io.opcua_endpoint import OpcUaEndpoint, unit_id


def test_unit_ids_are_the_unece_codes_bytes() -> None:
    # OPC UA Part 8: UnitId = the code's characters, first one in the highest byte
    assert unit_id("CEL") == 0x43454C == 4408652
    assert unit_id("2A") == 0x3241
    assert unit_id("NU") == 0x4E55
    assert unit_id("BAR") == 0x424152


def test_browse_path_units_and_ranges() -> None:
    tags = load_tag_map()

    async def scenario() -> dict[str, Any]:
        ep = OpcUaEndpoint(ProcessImage(tags), "opc.tcp://127.0.0.1:0")
        await ep.start()
        out: dict[str, Any] = {}
        try:
            async with Client(f"opc.tcp://127.0.0.1:{ep.port}", timeout=10) as cl:
                ns = await cl.get_namespace_index(ep.namespace_uri)
                out["ns"] = ns
                objects = cl.nodes.objects
                folder = await objects.get_child([f"{ns}:PLC"])
                out["folder_browse_name"] = await folder.read_browse_name()
                try:
                    await objects.get_child(["0:PLC"])
                    out["ns0"] = "found"
                except ua.UaStatusCodeError as err:
                    out["ns0"] = err.code
                speed = await objects.get_child([f"{ns}:PLC", f"{ns}:output_speed_set_rad_s"])
                out["speed_id"] = speed.nodeid
                eu = await speed.get_child(["0:EngineeringUnits"])
                out["eu"] = await eu.read_value()
                rng = await speed.get_child(["0:EURange"])
                out["range"] = await rng.read_value()
                torque = await objects.get_child([f"{ns}:PLC", f"{ns}:input_torque_set_nm"])
                out["torque_eu"] = await (
                    await torque.get_child(["0:EngineeringUnits"])
                ).read_value()
                estop = await objects.get_child([f"{ns}:PLC", f"{ns}:estop"])
                out["estop_props"] = [
                    (await p.read_browse_name()).Name for p in await estop.get_properties()
                ]
        finally:
            await ep.close()
        return out

    res = asyncio.run(scenario())
    ns = res["ns"]
    assert res["folder_browse_name"] == ua.QualifiedName("PLC", ns)
    assert res["ns0"] == ua.StatusCodes.BadNoMatch  # namespace 0 is the OPC Foundation's
    assert res["speed_id"] == ua.NodeId("output_speed_set_rad_s", ns)
    eu = res["eu"]
    assert (eu.NamespaceUri, eu.UnitId) == (
        "http://www.opcfoundation.org/UA/units/un/cefact",
        0x3241,  # "2A": radian per second
    )
    assert (eu.DisplayName.Text, eu.Description.Text) == ("rad/s", "radian per second")
    speed = {t.name: t for t in tags}["output_speed_set_rad_s"]
    assert (res["range"].Low, res["range"].High) == (speed.minimum, speed.maximum) == (0, 600)
    assert res["torque_eu"].UnitId == 0x4E55  # "NU": newton metre
    assert res["estop_props"] == []  # a bool is no analog item
