"""The reference automation's smoke plan with the PLC over S7 instead of Modbus/TCP.

``--plc s7``: every PLC command and actual value of the plan goes over python-snap7's client
to the bench's S7 server (the TCU stays on CAN); the good unit passes every procedure, as it
does over Modbus, and no Modbus request is made.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from automation.matrix import Server

if TYPE_CHECKING:
    from collections.abc import Iterator

PLAN = Path(__file__).resolve().parents[2] / "automation" / "plans" / "smoke.toml"

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("smoke_s7"))
    yield s
    s.stop()


def test_the_good_unit_passes_the_smoke_plan_with_the_plc_over_s7(server: Server) -> None:
    code, res, text = server.automation(PLAN, "s7", ("--plc", "s7"))
    assert (code, res["passed"]) == (0, True), text
    assert {p["name"] for p in res["procedures"] if not p["passed"]} == set()
    fieldbus = server.request({"cmd": "status"})["result"]["plc"]["fieldbus"]
    assert fieldbus["ModbusEndpoint"]["reads"] == fieldbus["ModbusEndpoint"]["writes"] == 0
    s7 = fieldbus["S7Endpoint"]
    assert s7["reads"] > 100
    assert s7["writes"] > 100  # the heartbeat alone: 10 writes a second
    assert s7["refused"] == {}
    assert res["comms"]["s7_reconnects"] == res["comms"]["modbus_reconnects"] == 0
