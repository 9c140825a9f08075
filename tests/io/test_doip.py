"""UDS over DoIP against a real ``bench-server run`` (split mode): doipclient, udsoncan, raw bytes.

One server on free loopback ports for the module.  The same UDS requests go over CAN
(ISO-TP through socketcand) and over DoIP in the same run and must give the same bytes; a
tester connects by IP (no broadcast); every NACK and routing activation code is checked with
exact bytes on raw sockets; two testers work at once, each getting only its own answers.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from typing import TYPE_CHECKING, Any

import can
import pytest
from doipclient.client import DoIPClient

from automation.matrix import Server
from tests.helpers.doip import TCU, CanUds, RawTester, activation, diag, doip_connection, msg

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

MASK = 0x5A3C96E1
VIN = b"WDD2050001A000001"
pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("doip"))
    yield s
    s.stop()


# -- the same bytes as CAN ------------------------------------------------------------------
Step = tuple[str, "bytes | Callable[[list[bytes]], bytes]", "str | int"]


def _key(seed_response: bytes) -> bytes:
    return b"\x27\x02" + (int.from_bytes(seed_response[2:6], "big") ^ MASK).to_bytes(4, "big")


def _bad_key(seed_response: bytes) -> bytes:
    return b"\x27\x02" + (int.from_bytes(seed_response[2:6], "big") ^ MASK ^ 1).to_bytes(4, "big")


#: (name, request or request from the last response, compare: "=" exact bytes, n: the first
#: n bytes and the length, "none": no response) -- every service and NRC path of the server
STEPS: list[Step] = [
    ("10 01 default", b"\x10\x01", "="),
    ("3E 00", b"\x3e\x00", "="),
    ("3E 80 suppressed", b"\x3e\x80", "none"),
    ("22 F190 VIN (multi-frame)", b"\x22\xf1\x90", "="),
    ("22 F18C serial", b"\x22\xf1\x8c", "="),
    ("22 F189 software", b"\x22\xf1\x89", "="),
    ("22 F190 F18C", b"\x22\xf1\x90\xf1\x8c", "="),
    ("22 0101 speeds", b"\x22\x01\x01", 3),
    ("22 0102 pressures", b"\x22\x01\x02", 3),
    ("22 0103 states", b"\x22\x01\x03", 3),
    ("22 0104 gear", b"\x22\x01\x04", 3),
    ("22 1234 unknown", b"\x22\x12\x34", "="),
    ("2F in default", b"\x2f\x02\x06\x03\x1f\x40", "="),
    ("14 FFFFFF", b"\x14\xff\xff\xff", "="),
    ("19 01 08", b"\x19\x01\x08", "="),
    ("19 02 08", b"\x19\x02\x08", "="),
    ("10 03 extended", b"\x10\x03", "="),
    ("27 01 seed", b"\x27\x01", 2),
    ("27 02 key", _key, "="),
    ("27 01 unlocked: zero seed", b"\x27\x01", "="),
    ("2F 0201 3 bar", b"\x2f\x02\x01\x03\x0b\xb8", "="),
    ("2F 0201 back to the ECU", b"\x2f\x02\x01\x00", "="),
    ("31 03 never run", b"\x31\x03\x02\x02", "="),
    ("31 02 nothing running", b"\x31\x02\x02\x01", "="),
    ("31 01 0201 3->4", b"\x31\x01\x02\x01\x03\x04\x00\xfa", 4),
    ("31 03 result", b"\x31\x03\x02\x01", 4),
    ("10 40 EOL", b"\x10\x40", "="),
    ("27 01 seed (EOL)", b"\x27\x01", 2),
    ("27 02 key (EOL)", _key, "="),
    ("2E F190", b"\x2e\xf1\x90WDD2050001A999999", "="),
    ("22 F190 written", b"\x22\xf1\x90", "="),
    ("2E F190 back", b"\x2e\xf1\x90" + VIN, "="),
    ("2E F190 short", b"\x2e\xf1\x90WDD", "="),
    ("85 unknown service", b"\x85\x00", "="),
    ("11 07 bad sub-function", b"\x11\x07", "="),
    ("3E bad length", b"\x3e", "="),
    ("10 03 relock", b"\x10\x03", "="),
    ("27 02 before a seed", b"\x27\x02\x00\x00\x00\x00", "="),
    ("27 01 seed 1", b"\x27\x01", 2),
    ("27 02 wrong 1", _bad_key, "="),
    ("27 01 seed 2", b"\x27\x01", 2),
    ("27 02 wrong 2", _bad_key, "="),
    ("27 01 seed 3", b"\x27\x01", 2),
    ("27 02 wrong 3: exceeded", _bad_key, "="),
    ("27 01 delay not expired", b"\x27\x01", "="),
    ("2F locked", b"\x2f\x02\x01\x03\x0b\xb8", "="),
    ("10 01", b"\x10\x01", "="),
    ("10 40 from default", b"\x10\x40", "="),
    ("27 01 not in session", b"\x27\x01", "="),
    ("11 01 reset", b"\x11\x01", "="),
]


def exchange(conn: Any, payload: bytes, none: bool = False) -> list[bytes]:
    """Send one request; return its responses (pendings, then the final one)."""
    conn.send(payload)
    out: list[bytes] = []
    r = conn.wait_frame(timeout=0.5 if none else 5.0)
    while r is not None:
        out.append(bytes(r))
        if not (len(r) == 3 and r[0] == 0x7F and r[2] == 0x78):
            break
        r = conn.wait_frame(timeout=10.0)
    return out


def run_steps(conn: Any) -> list[list[bytes]]:
    got: list[list[bytes]] = []
    last = b""
    for _, req, mode in STEPS:
        payload = req(last) if callable(req) else req
        got.append(exchange(conn, payload, mode == "none"))
        last = got[-1][-1] if got[-1] else b""
    return got


def test_every_uds_service_gives_the_same_bytes_over_doip_as_over_can(server: Server) -> None:
    watcher = RawTester(server.doip_port)  # a DoIP tester that asks nothing: gets nothing
    assert watcher.activate(0x0E7F) == msg(0x0006, bytes.fromhex("0e7f07e11000000000"))
    can_uds = CanUds(server.can_port)
    try:
        with can_uds.conn.open():
            over_can = run_steps(can_uds.conn)
    finally:
        can_uds.close()
    assert watcher.recv(0.5) is None
    assert not watcher.closed
    watcher.close()
    assert server.request({"cmd": "reset", "gear": "3", "output_speed_rad_s": 100.0})["ok"]
    time.sleep(10.5)  # the security lockout (10 s) of the CAN run's third wrong key is over
    sniffer = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1",
                      port=server.can_port)  # fmt: skip
    seen: list[can.Message] = []
    notifier = can.Notifier(sniffer, [seen.append])
    try:
        with doip_connection(server.doip_port) as conn:
            over_doip = run_steps(conn)
    finally:
        notifier.stop()
        sniffer.shutdown()
    assert [m for m in seen if m.arbitration_id in (0x7E1, 0x7E9)] == []  # none onto CAN
    for (name, _, mode), a, b in zip(STEPS, over_can, over_doip, strict=True):
        if mode in ("=", "none"):
            assert a == b, name
        else:
            assert [len(r) for r in a] == [len(r) for r in b], name
            assert [r[:mode] for r in a] == [r[:mode] for r in b], name
    routine = dict(zip([s[0] for s in STEPS], over_doip, strict=True))["31 01 0201 3->4"]
    assert routine[0] == b"\x7f\x31\x78"
    assert routine[-1][:4] == b"\x71\x01\x02\x01"
    assert over_doip[3] == [b"\x62\xf1\x90" + VIN]
    assert over_doip[2] == []  # suppressed


# -- vehicle identification -----------------------------------------------------------------
def _udp(port: int, data: bytes, timeout: float = 2.0) -> bytes | None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.sendto(data, ("127.0.0.1", port))
        try:
            return s.recvfrom(4096)[0]
        except TimeoutError:
            return None


def test_a_tester_finds_the_tcu_by_ip_without_broadcast(server: Server) -> None:
    answer = msg(0x0004, VIN + bytes.fromhex("07e10200000007e10200000007e10000"))
    assert _udp(server.doip_udp_port, msg(0x0001)) == answer
    assert _udp(server.doip_udp_port, msg(0x0001, version=0xFF)) == answer  # default version
    assert _udp(server.doip_udp_port, msg(0x0002, bytes.fromhex("0200000007e1"))) == answer
    assert _udp(server.doip_udp_port, msg(0x0003, VIN)) == answer
    assert _udp(server.doip_udp_port, msg(0x0003, b"WDD2050001A000002"), 0.5) is None
    assert _udp(server.doip_udp_port, msg(0x0002, bytes(6)), 0.5) is None
    assert _udp(server.doip_udp_port, msg(0x4001)) == msg(0x4002, bytes.fromhex("01040000001003"))
    assert _udp(server.doip_udp_port, msg(0x4003)) == msg(0x4004, b"\x01")
    assert _udp(server.doip_udp_port, bytes.fromhex("02fe000100000000")) == msg(0, b"\x00")
    assert _udp(server.doip_udp_port, msg(0x0001, b"x")) == msg(0, b"\x04")
    assert _udp(server.doip_udp_port, msg(0x0005, bytes(7))) == msg(0, b"\x01")
    # doipclient by IP, unicast to the configured UDP port: no broadcast, no announcement
    with DoIPClient("127.0.0.1", TCU, tcp_port=server.doip_port,
                    udp_port=server.doip_udp_port) as client:  # fmt: skip
        vid = client.request_vehicle_identification()
        assert (vid.vin, vid.logical_address, vid.eid) == (VIN.decode(), TCU, bytes.fromhex(
            "0200000007e1"))  # fmt: skip
        assert client.request_vehicle_identification(vin=VIN.decode()).logical_address == TCU
        assert client.request_alive_check().source_address == TCU
        assert client.request_entity_status().max_data_size == 4099


# -- generic header NACKs -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("data", "code", "closes"),
    [
        (bytes.fromhex("02fe000700000000"), 0x00, True),  # inverse wrong
        (msg(0x0007, version=3), 0x00, True),  # another protocol version
        (msg(0x1234, b"abc"), 0x01, False),  # unknown payload type
        (msg(0x0001), 0x01, False),  # vehicle identification: UDP only
        (bytes.fromhex("02fd800100001004") + bytes(4100), 0x02, False),  # 4100 > 4099
        (bytes.fromhex("02fd8001ffffffff") + bytes(10), 0x02, False),  # length 2^32 - 1
        (msg(0x0005, bytes(8)), 0x04, True),  # routing activation is 7 or 11 bytes
        (msg(0x8001, bytes(4)), 0x04, True),  # a diagnostic message without data
    ],
)
def test_each_generic_header_nack(server: Server, data: bytes, code: int, closes: bool) -> None:
    t = RawTester(server.doip_port)
    try:
        t.send(data)
        assert t.recv() == msg(0x0000, bytes((code,)))
        if closes:
            assert t.is_closed()
        elif data[4:8] != b"\xff\xff\xff\xff":  # (that one swallows what follows)
            t.send(msg(0x0007))  # the stream goes on
            assert t.recv() == msg(0x0008, b"\x07\xe1")
    finally:
        t.close()


# -- routing activation ---------------------------------------------------------------------
def _ra(sa: int, code: int) -> bytes:
    return msg(0x0006, struct.pack("!HHBL", sa, TCU, code, 0))


def test_routing_activation_codes(server: Server) -> None:
    p = server.doip_port
    t = RawTester(p)
    assert t.activate(0x0D00) == _ra(0x0D00, 0x00)  # not a tester's address: closed
    assert t.is_closed()
    t = RawTester(p)
    assert t.activate(0x0E10, kind=0x42) == _ra(0x0E10, 0x06)  # unsupported type: closed
    assert t.is_closed()
    a = RawTester(p)
    assert a.activate(0x0E10) == _ra(0x0E10, 0x10)
    assert a.activate(0x0E10) == _ra(0x0E10, 0x10)  # again, the same address: fine
    b = RawTester(p)
    b.send(activation(0x0E10))  # active on socket a, which answers the alive check
    assert a.recv() == msg(0x0007)
    a.send(msg(0x0008, b"\x0e\x10"))
    assert b.recv() == _ra(0x0E10, 0x03)
    assert b.is_closed()
    c = RawTester(p)
    t0 = time.monotonic()
    assert c.activate(0x0E10) == _ra(0x0E10, 0x10)  # a stays silent: it is closed, c gets it
    assert 0.4 < time.monotonic() - t0 < 2.0
    assert a.recv() == msg(0x0007)
    assert a.is_closed()
    assert c.activate(0x0E11) == _ra(0x0E11, 0x02)  # another address on c's socket: closed
    assert c.is_closed()


# -- diagnostic messages --------------------------------------------------------------------
def test_diagnostic_message_ack_nack_and_the_answer(server: Server) -> None:
    t = RawTester(server.doip_port)
    t.send(diag(0x0E20, TCU, b"\x3e\x00"))  # not activated
    assert t.recv() == msg(0x8003, bytes.fromhex("07e10e2002"))
    assert t.is_closed()
    t = RawTester(server.doip_port)
    assert t.activate(0x0E20) == _ra(0x0E20, 0x10)
    t.send(diag(0x0E21, TCU, b"\x3e\x00"))  # not the activated source address: closed
    assert t.recv() == msg(0x8003, bytes.fromhex("07e10e2102"))
    assert t.is_closed()
    t = RawTester(server.doip_port)
    assert t.activate(0x0E20) == _ra(0x0E20, 0x10)
    t.send(diag(0x0E20, 0x1234, b"\x3e\x00"))  # unknown target: NACK, the socket stays
    assert t.recv() == msg(0x8003, bytes.fromhex("12340e2003"))
    t.send(diag(0x0E20, TCU, b"\x3e\x00"))
    assert t.recv() == msg(0x8002, bytes.fromhex("07e10e2000"))
    assert t.recv() == msg(0x8001, bytes.fromhex("07e10e20") + b"\x7e\x00")
    t.send(diag(0x0E20, 0xE400, b"\x22\xf1\x90"))  # functional: answered from the TCU
    assert t.recv() == msg(0x8002, bytes.fromhex("e4000e2000"))
    assert t.recv() == msg(0x8001, bytes.fromhex("07e10e20") + b"\x62\xf1\x90" + VIN)
    for req in (b"\x85\x00", b"\x22\x12\x34"):  # functional: NRC 11 / 31 are not sent
        t.send(diag(0x0E20, 0xE400, req))
        assert t.recv() == msg(0x8002, bytes.fromhex("e4000e2000"))
        assert t.recv(0.5) is None
    t.send(diag(0x0E20, TCU, b"\x85\x00"))  # physical: they are
    assert t.recv() == msg(0x8002, bytes.fromhex("07e10e2000"))
    assert t.recv() == msg(0x8001, bytes.fromhex("07e10e20") + b"\x7f\x85\x11")
    t.send(msg(0x0007))  # the tester asks if the entity is alive
    assert t.recv() == msg(0x0008, b"\x07\xe1")
    t.close()


# -- two testers at once --------------------------------------------------------------------
def test_two_testers_at_once_each_get_their_own_answers(server: Server) -> None:
    results: dict[int, Any] = {}

    def tester(sa: int, req: bytes, want: bytes) -> None:
        try:
            with doip_connection(server.doip_port, sa) as conn:
                got = [exchange(conn, req) for _ in range(50)]
            results[sa] = all(g == [want] for g in got) or got
        except Exception as err:  # reported below
            results[sa] = f"{type(err).__name__}: {err}"

    threads = [
        threading.Thread(target=tester, args=(0x0E01, b"\x22\xf1\x90", b"\x62\xf1\x90" + VIN)),
        threading.Thread(target=tester, args=(0x0E02, b"\x3e\x00", b"\x7e\x00")),
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert results == {0x0E01: True, 0x0E02: True}
    st = server.request({"cmd": "status"})["result"]["doip"]
    assert st.get("responses_dropped", 0) == 0
