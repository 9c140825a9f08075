"""The reference automation's smoke plan over the bench's other transports, in one run.

``--plc s7 --uds-transport doip``: every PLC command and actual value goes over python-snap7's
client to the bench's S7 server, and every UDS step (sessions, security access, the routines
with their response-pending answers, DID reads) over doipclient to the bench's DoIP entity;
the command and status frames stay on CAN (socketcand). The good unit passes every procedure,
as it does over Modbus and ISO-TP, and no Modbus request is made. (One run for both options:
each run of the plan takes ~75 s of the suite.)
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
    s = Server(tmp_path_factory.mktemp("smoke_s7_doip"))
    yield s
    s.stop()


def test_the_smoke_plan_passes_with_the_plc_over_s7_and_uds_over_doip(server: Server) -> None:
    code, res, text = server.automation(PLAN, "s7_doip", ("--plc", "s7", "--uds-transport", "doip"))
    assert (code, res["passed"]) == (0, True), text
    assert {p["name"] for p in res["procedures"] if not p["passed"]} == set()
    status = server.request({"cmd": "status"})["result"]
    fieldbus = status["plc"]["fieldbus"]
    assert fieldbus["ModbusEndpoint"]["reads"] == fieldbus["ModbusEndpoint"]["writes"] == 0
    s7 = fieldbus["S7Endpoint"]
    assert s7["reads"] > 100
    assert s7["writes"] > 100  # the heartbeat alone: 10 writes a second
    assert s7["refused"] == {}
    assert res["comms"]["s7_reconnects"] == res["comms"]["modbus_reconnects"] == 0
    doip = status["doip"]
    assert doip["requests"] > 20  # the UDS steps went over DoIP ...
    assert doip["routing_10"] >= 3  # ... on a socket activated per procedure that uses UDS
    assert doip["responses"] >= doip["requests"]  # the pendings and final answers too
    assert doip.get("responses_dropped", 0) == 0
