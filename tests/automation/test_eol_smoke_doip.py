"""The reference automation's smoke plan with its UDS steps over DoIP (one option).

The command and status frames stay on CAN (socketcand); every UDS step (sessions, security
access, the routines with their response-pending answers, DID reads) goes to the bench's
DoIP entity instead of ISO-TP, as ``--uds-transport doip --doip-port N`` says.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from automation.matrix import Server

if TYPE_CHECKING:
    from collections.abc import Iterator

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "automation" / "plans" / "smoke.toml"

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("eol-doip"))
    yield s
    s.stop()


def test_the_smoke_plan_passes_with_uds_over_doip(server: Server) -> None:
    code, res, text = server.automation(PLAN, "doip", ("--uds-transport", "doip"))
    assert code == 0, text
    assert res["passed"], text
    doip = server.request({"cmd": "status"})["result"]["doip"]
    assert doip["requests"] > 20  # the UDS steps went over DoIP ...
    assert doip["routing_10"] >= 3  # ... on a socket activated per procedure that uses UDS
    assert doip["responses"] >= doip["requests"]  # the pendings and final answers too
    assert doip.get("responses_dropped", 0) == 0
