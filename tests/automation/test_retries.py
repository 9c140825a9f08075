"""The automation's retries, against ``bench-server run`` with a connection lost on purpose.

A test-side TCP proxy (``tests/helpers/proxy.py``) sits between ``bench-automation run`` and
the real server, and loses exactly one thing: the Modbus connection, closed when the init's
first output speed write arrives (the write never reaches the server), and the TCU's response
to the overlap shift's 10 03 (one socketcand frame from 0x7E9, dropped). The automation
reconnects and writes again, waits P2 and asks again -- once each -- and the plan passes; the
JSON and JUnit reports count it where it happened. A request id the TCU does not listen on
answers nothing: the request is sent 1 + ``[uds] retries`` times, then the procedure fails
with udsoncan's TimeoutException.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Any

import pytest

from automation.matrix import Server
from tests.automation.test_eol_smoke import PLAN, ROOT
from tests.helpers.proxy import Rule, TcpProxy, modbus_frames, socketcand_frames, socketcand_id

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

NONE = {"modbus_reconnects": 0, "modbus_retries": 0, "s7_reconnects": 0, "s7_retries": 0,
        "uds_timeouts": 0, "uds_retries": 0}  # fmt: skip
FC16, OUTPUT_SPEED_SET = 0x10, b"\x00\x01"  # write multiple registers, holding 1-2


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("retries"))
    yield s
    s.stop()


def automation(
    tmp: Path, modbus_port: int, can_port: int, procedures: list[str], extra: str = ""
) -> tuple[int, dict[str, Any], ET.Element]:
    plan = tmp / "plan.toml"
    plan.write_text(
        f'extends = "{PLAN}"\ndbc_file = "{ROOT / "configs" / "tcu_eol.dbc"}"\n'
        f"procedures = {json.dumps(procedures)}\n{extra}"
    )
    out, junit = tmp / "out.json", tmp / "out.xml"
    p = subprocess.run(
        [sys.executable, "-m", "automation", "run", str(plan), "--modbus-port", str(modbus_port),
         "--can-port", str(can_port), "--json", str(out), "--junit", str(junit)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.exists(), p.stdout + p.stderr
    return p.returncode, json.loads(out.read_text()), ET.parse(junit).getroot()


def properties(root: ET.Element, suite: str) -> dict[str, int]:
    ts = next(s for s in root if s.get("name") == suite)
    return {p.get("name", ""): int(p.get("value", "")) for p in ts.iterfind("properties/property")}


def test_a_lost_connection_and_a_lost_response_are_retried_once_and_reported(
    server: Server, tmp_path: Path
) -> None:
    modbus = TcpProxy(server.modbus_port, modbus_frames)
    can = TcpProxy(server.can_port, socketcand_frames)
    try:
        modbus.arm(Rule("up", lambda m: m[7] == FC16 and m[8:10] == OUTPUT_SPEED_SET, "close"))
        can.arm(Rule("down", lambda m: socketcand_id(m) == 0x7E9, "drop"))
        code, res, junit = automation(tmp_path, modbus.port, can.port, ["init", "overlap_upshift"])
    finally:
        modbus.close()
        can.close()
    assert len(modbus.fired) == len(can.fired) == 1  # one loss each, as armed
    assert modbus.accepted == 2  # the first connection and the reconnect
    # the one frame lost: the single-frame positive response to 10 03 (6 bytes: 50 03, P2, P2*)
    assert can.fired[0][1].split()[4].startswith(b"065003")
    init, shift = res["procedures"]
    assert (code, res["passed"], init["passed"], shift["passed"]) == (0, True, True, True)
    assert init["comms"] == NONE | {"modbus_reconnects": 1, "modbus_retries": 1}
    assert shift["comms"] == NONE | {"uds_timeouts": 1, "uds_retries": 1}
    assert res["comms"] == NONE | {"modbus_reconnects": 1, "modbus_retries": 1,
                                   "uds_timeouts": 1, "uds_retries": 1}  # fmt: skip
    assert properties(junit, "init") == init["comms"]
    assert properties(junit, "overlap_upshift") == shift["comms"]


def test_a_tcu_that_never_answers_is_asked_one_plus_retries_times(
    server: Server, tmp_path: Path
) -> None:
    code, res, junit = automation(
        tmp_path, server.modbus_port, server.can_port, ["init", "overlap_upshift"],
        "[uds]\nrequest_id = 0x7E0\np2_timeout_s = 0.3\nretries = 1\n",
    )  # fmt: skip
    init, shift = res["procedures"]
    assert (code, init["passed"], shift["passed"]) == (1, True, False)
    assert shift["error"].startswith("TimeoutException: Did not receive response in time. P2 ")
    assert shift["comms"] == NONE | {"uds_timeouts": 2, "uds_retries": 1}
    assert properties(junit, "overlap_upshift") == shift["comms"]
