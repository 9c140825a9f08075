"""Modbus/TCP sessions on loopback, captured and dissected by Wireshark's tshark.

Two sessions: the reference automation against ``bench-server run`` (a real session), and
the conformance cases below.

A pymodbus client reads and writes every table, then the raw frames of the conformance cases
(every limit, map end and unsupported code) go to the same endpoint.  Wireshark's Modbus/TCP
dissector must find nothing malformed, and must decode each exception response with the
transaction id, function code and exception code the spec requires.  Needs ``tshark``
(Debian package tshark, installed by scripts/sysdeps.sh as root) and the right to capture on
``lo``; skipped with the reason otherwise.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from typing import TYPE_CHECKING

import pytest
from pymodbus.client import ModbusTcpClient

from tests.helpers.modbus_thread import ModbusThread
from tests.io.test_modbus_conformance import CASES, TAGS, UNIT, VALUES, ask, mbap

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

TSHARK = shutil.which("tshark")
pytestmark = pytest.mark.skipif(TSHARK is None, reason="tshark missing (Debian package tshark)")
TID0 = 0x4000  # raw frames' transaction ids, above the client's
PROBE = 0x3FFF


@pytest.fixture(scope="module")
def server() -> Iterator[ModbusThread]:
    srv = ModbusThread(TAGS, VALUES, unit_id=UNIT)
    yield srv
    srv.stop()


def tshark(*args: str, check: bool = True) -> str:
    assert TSHARK is not None
    out = subprocess.run([TSHARK, *args], capture_output=True, text=True, timeout=60, check=check)
    return out.stdout


def wait_until_captured(port: int, path: Path) -> None:
    """tshark says "Capturing on" before its filter sees packets: probe until one is in."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        ask(port, mbap(PROBE, b"\x03\x00\x00\x00\x01"))
        time.sleep(0.1)
        seen = tshark("-r", str(path), "-Y", f"tcp.port=={port}", "-c", "1", check=False)
        if path.exists() and seen:
            return
    pytest.fail("tshark captured nothing in 10 s")


def start_capture(port: int, path: Path) -> subprocess.Popen[str]:
    assert TSHARK is not None
    cmd = [TSHARK, "-i", "lo", "-f", f"tcp port {port}", "-w", str(path)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    said = []  # warnings (running as root), then "Capturing on 'Loopback: lo'", or why not
    while (line := proc.stderr.readline()) and "Capturing on" not in line:
        said.append(line.strip())
    if not line:
        proc.wait(10)
        pytest.skip(f"tshark cannot capture on lo: {' '.join(said)}")
    return proc


def client_session(port: int) -> int:
    """Read and write every table; return the client's port."""
    with ModbusTcpClient("127.0.0.1", port=port) as c:
        assert not c.read_coils(0, count=2000, device_id=UNIT).isError()
        assert not c.read_discrete_inputs(1990, count=10, device_id=UNIT).isError()
        assert not c.read_holding_registers(0, count=125, device_id=UNIT).isError()
        assert not c.read_input_registers(100, count=25, device_id=UNIT).isError()
        assert not c.write_coil(5, True, device_id=UNIT).isError()
        assert not c.write_coils(0, [True, False] * 984, device_id=UNIT).isError()
        assert not c.write_register(3, 0x1234, device_id=UNIT).isError()
        assert not c.write_registers(0, list(range(123)), device_id=UNIT).isError()
        assert c.read_holding_registers(125, count=1, device_id=UNIT).exception_code == 2
        assert c.write_register(125, 1, device_id=UNIT).exception_code == 2
        assert c.socket is not None
        return int(c.socket.getsockname()[1])


def test_wireshark_dissects_the_session_without_complaint(
    server: ModbusThread, tmp_path: Path
) -> None:
    port = server.port
    pcap = tmp_path / "modbus.pcapng"
    proc = start_capture(port, pcap)
    try:
        wait_until_captured(port, pcap)
        client = client_session(port)
        for i, (request, answer, _) in enumerate(CASES.values()):
            assert ask(port, mbap(TID0 + i, request)) == mbap(TID0 + i, answer)
        time.sleep(0.5)  # let the last segments reach the capture
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(20)
    server.ep.drain()
    as_mbtcp = ("-o", f"mbtcp.tcp.port:{port}")  # its port: requests and responses told apart
    # the server's answers and the client's requests (some raw requests are malformed on purpose)
    ours = f"(tcp.srcport=={port} || tcp.srcport=={client})"
    for complaint in ("_ws.malformed", "_ws.expert.severity >= warning"):
        assert tshark("-r", str(pcap), *as_mbtcp, "-Y", f"{complaint} && {ours}") == ""
    fields = ("-T", "fields", "-e", "mbtcp.trans_id", "-e", "modbus.func_code")
    exceptions = tshark(
        "-r", str(pcap), *as_mbtcp, "-Y", f"modbus.exception_code && tcp.srcport=={port}",
        *fields, "-e", "modbus.exception_code", "-e", "mbtcp.unit_id",
    )  # fmt: skip
    seen = {tuple(int(v, 0) for v in line.split("\t")) for line in exceptions.splitlines()}
    expected = {
        (TID0 + i, answer[0] & 0x7F, answer[1], UNIT)
        for i, (_, answer, _) in enumerate(CASES.values())
        if answer[0] & 0x80
    }
    assert expected <= seen  # and two from the client: 02 for FC03 and FC06 beyond the map
    assert {(fc, code) for _, fc, code, _ in seen - expected} == {(3, 2), (6, 2)}


def test_the_reference_automation_s_session_dissects_without_complaint(tmp_path: Path) -> None:
    """``bench-server run`` and the reference automation (init and speed sensors) on loopback."""
    import json
    import sys

    from tests.automation.test_eol_smoke import PLAN, Server

    srv = Server(tmp_path)
    pcap = tmp_path / "automation.pcapng"
    try:
        port = srv.modbus_port
        proc = start_capture(port, pcap)
        try:
            wait_until_captured(port, pcap)
            run = subprocess.run(
                [sys.executable, "-m", "automation", "run", str(PLAN), "--only",
                 "init,speed_sensors", "--modbus-port", str(port), "--can-port",
                 str(srv.can_port), "--json", str(tmp_path / "run.json")],
                capture_output=True, text=True, timeout=300, check=False,
            )  # fmt: skip
            time.sleep(0.5)  # let the last segments reach the capture
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(20)
    finally:
        srv.proc.send_signal(signal.SIGINT)
        srv.proc.communicate(timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert json.loads((tmp_path / "run.json").read_text())["passed"] is True
    as_mbtcp = ("-o", f"mbtcp.tcp.port:{port}")
    for complaint in ("_ws.malformed", "_ws.expert.severity >= warning"):
        assert tshark("-r", str(pcap), *as_mbtcp, "-Y", f"{complaint} && mbtcp") == ""
    answers = tshark("-r", str(pcap), *as_mbtcp, "-Y", f"modbus && tcp.srcport=={port}",
                     "-T", "fields", "-e", "modbus.func_code")  # fmt: skip
    codes = [int(v, 0) for v in answers.split()]
    assert len(codes) >= 20  # the automation's polling: a real session, not a handful
    assert {3, 4, 5} <= set(codes)  # registers read, coils written: answered, not refused
    assert not [c for c in codes if c & 0x80]  # the good unit's session: no exception
