"""DoIP timers, authentication, the socket limit and a routine's answers (single mode).

A ``bench-server run`` with ``runtime.processes = "single"``, short timers (initial
inactivity 1 s, general inactivity 3 s), a routing activation that needs the OEM field
0x12345678, room for two activated testers and 1 KiB of requests waiting for the cycle.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from typing import TYPE_CHECKING

import can
import pytest

from automation.matrix import Server
from tests.helpers.doip import TCU, RawTester, activation, diag, doip_connection, msg
from tests.io.test_doip import MASK, exchange

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

OEM = 0x12345678
pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(
        tmp_path_factory.mktemp("doip-timers"),
        base='[runtime]\nprocesses = "single"\n',
        doip=f"initial_inactivity_s = 1.0\ngeneral_inactivity_s = 3.0\nauthentication = {OEM}\n"
        "max_testers = 2\nbuffer_bytes = 1024\n",
    )
    yield s
    s.stop()


def _ra(sa: int, code: int) -> bytes:
    return msg(0x0006, struct.pack("!HHBL", sa, TCU, code, 0))


def test_initial_inactivity_closes_a_socket_never_activated(server: Server) -> None:
    t = RawTester(server.doip_port)
    t0 = time.monotonic()
    time.sleep(0.4)
    t.send(msg(0x0007))  # traffic, but no activation: the timer runs on
    assert t.recv() == msg(0x0008, b"\x07\xe1")
    assert t.is_closed(3.0)
    assert 0.8 < time.monotonic() - t0 < 2.0


def test_general_inactivity_closes_a_silent_socket(server: Server) -> None:
    t = RawTester(server.doip_port)
    assert t.activate(0x0E30, oem=OEM) == _ra(0x0E30, 0x10)
    for _ in range(8):  # 4 s, more than the 3 s: kept open by what it sends
        time.sleep(0.5)
        t.send(msg(0x0007))
        assert t.recv() == msg(0x0008, b"\x07\xe1")
    t0 = time.monotonic()
    assert t.is_closed(6.0)
    assert 2.5 < time.monotonic() - t0 < 4.5


def test_a_request_larger_than_the_free_buffer_is_out_of_memory(server: Server) -> None:
    t = RawTester(server.doip_port)
    assert t.activate(0x0E32, oem=OEM) == _ra(0x0E32, 0x10)
    t.send(diag(0x0E32, TCU, b"\x22" + bytes(2000)))  # 2004 bytes: below 4099, above 1024
    assert t.recv() == msg(0x0000, b"\x03")  # discarded; the socket goes on
    t.send(diag(0x0E32, TCU, b"\x3e\x00"))
    assert t.recv() == msg(0x8002, bytes.fromhex("07e10e3200"))
    assert t.recv() == msg(0x8001, bytes.fromhex("07e10e32") + b"\x7e\x00")
    t.close()


def test_missing_authentication_keeps_the_socket_open(server: Server) -> None:
    t = RawTester(server.doip_port)
    assert t.activate(0x0E31) == _ra(0x0E31, 0x04)
    assert t.activate(0x0E31, oem=OEM ^ 1) == _ra(0x0E31, 0x04)
    assert t.activate(0x0E31, oem=OEM) == _ra(0x0E31, 0x10)
    t.close()


def test_every_socket_taken_and_alive(server: Server) -> None:
    a, b, c = (RawTester(server.doip_port) for _ in range(3))
    assert a.activate(0x0E41, oem=OEM) == _ra(0x0E41, 0x10)
    assert b.activate(0x0E42, oem=OEM) == _ra(0x0E42, 0x10)
    c.send(activation(0x0E43, oem=OEM))
    for t, sa in ((a, 0x0E41), (b, 0x0E42)):  # both asked whether they are alive: they are
        assert t.recv() == msg(0x0007)
        t.send(msg(0x0008, sa.to_bytes(2, "big")))
    assert c.recv() == _ra(0x0E43, 0x01)
    assert c.is_closed()
    d = RawTester(server.doip_port)  # b stays silent this time: closed, d gets its place
    d.send(activation(0x0E43, oem=OEM))
    assert a.recv() == msg(0x0007)
    a.send(msg(0x0008, b"\x0e\x41"))
    assert b.recv() == msg(0x0007)
    assert d.recv() == _ra(0x0E43, 0x10)
    assert b.is_closed()
    a.close()
    d.close()


def test_a_routines_pending_and_final_answer_reach_only_its_tester(server: Server) -> None:
    other = RawTester(server.doip_port)
    assert other.activate(0x0E51, oem=OEM) == _ra(0x0E51, 0x10)
    sniffer = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1",
                      port=server.can_port)  # fmt: skip
    seen: list[can.Message] = []
    notifier = can.Notifier(sniffer, [seen.append])
    try:
        with doip_connection(server.doip_port, 0x0E50, oem=OEM) as conn:
            assert exchange(conn, b"\x10\x03")[0][:2] == b"\x50\x03"
            seed = exchange(conn, b"\x27\x01")[0]
            key = (int.from_bytes(seed[2:6], "big") ^ MASK).to_bytes(4, "big")
            assert exchange(conn, b"\x27\x02" + key) == [b"\x67\x02"]
            got = exchange(conn, b"\x31\x01\x02\x01\x03\x04\x00\xfa")
            assert exchange(conn, b"\x11\x01") == [b"\x51\x01"]
    finally:
        notifier.stop()
        sniffer.shutdown()
    assert got[0] == b"\x7f\x31\x78"
    assert got[-1][:4] == b"\x71\x01\x02\x01"
    assert [m for m in seen if m.arbitration_id in (0x7E1, 0x7E9)] == []
    assert other.recv(0.3) is None  # the other tester got nothing
    other.close()


def _run(tmp_path: Path, *args: str) -> str:
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--duration", "0.5", "--no-opcua",
         "--timing-log", str(tmp_path / "t.bstl"), *args],
        capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_a_taken_port_or_a_bad_value_stops_the_start_naming_the_field(tmp_path: Path) -> None:
    import socket

    with socket.socket() as taken, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        udp.bind(("127.0.0.1", 0))
        port, uport = taken.getsockname()[1], udp.getsockname()[1]
        line = _run(tmp_path, "--doip-port", str(port))
        assert line == (
            f"bench-server: option --doip-port: doip.tcp_port: DoIP cannot listen on "
            f"127.0.0.1:{port}: address already in use"
        )
        cfg = tmp_path / "bench.toml"
        cfg.write_text(f"[doip]\ntcp_port = 0\nudp_port = {uport}\n")
        line = _run(tmp_path, "--config", str(cfg))
        assert line == (
            f"bench-server: {cfg}: doip.udp_port: DoIP (UDP) cannot listen on "
            f"127.0.0.1:{uport}: address already in use"
        )
    cfg.write_text('[doip]\neid = "02:00"\n')
    line = _run(tmp_path, "--config", str(cfg))
    assert line.startswith(f"bench-server: {cfg}: doip.eid: ")
    assert "6 bytes as 12 hex digits" in line
