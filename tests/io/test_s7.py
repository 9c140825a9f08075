"""The bench PLC over S7 through the running server: python-snap7's client on loopback.

One ``bench-server run`` (split mode, the default) serves Modbus, OPC UA and S7 on free ports.
Every tag is read and written at its documented S7 address (the shipped tag map's ``s7``
fields); with the bench paused, S7, Modbus and OPC UA give the same values; refused writes
get their S7 return codes and change nothing; raw jobs get exact answers; idle connections and
garbage leave the server answering.  The write test runs last: it trips the e-stop.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
import subprocess
import sys
import time
import tomllib
from typing import TYPE_CHECKING, Any

import pytest
import snap7
from asyncua import Client as UaClient
from pymodbus.client import ModbusTcpClient
from snap7.error import S7ProtocolError

from bench_server.benchmarks.common import control, free_port
from bench_server.config.plc import DEFAULT_TAG_MAP, load_tag_map
from bench_server.core.image import Table
from bench_server.core.s7map import parse_address
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

TAGS = {t.name: t for t in load_tag_map()}
DOC = tomllib.loads(DEFAULT_TAG_MAP.read_text())["tags"]
FMT = {"bool": "", "int16": ">h", "uint16": ">H", "int32": ">i", "float32": ">f"}
COTP_CR = bytes.fromhex("0300001611e00000000100c0010ac1020100c2020101")
SETUP = bytes.fromhex("0300001902f08032010000000000080000f0000001000101e0")


class Bench:
    """The running server and its ports."""

    def __init__(self, proc: subprocess.Popen[str], ports: dict[str, int], ctl: str) -> None:
        self.proc, self.ports, self.ctl = proc, ports, ctl

    def request(self, cmd: dict[str, Any]) -> dict[str, Any]:
        reply = control(self.ctl, cmd)
        assert reply["ok"], reply
        return reply

    def status(self) -> dict[str, Any]:
        result: dict[str, Any] = self.request({"cmd": "status"})["result"]
        return result

    def s7(self) -> snap7.Client:
        c = snap7.Client()
        c.connect("127.0.0.1", 0, 1, self.ports["s7"])
        return c


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    tmp = tmp_path_factory.mktemp("s7")
    ports = {k: free_port() for k in ("s7", "modbus", "opcua")}
    ctl = f"tcp://127.0.0.1:{free_port()}"
    (tmp / "bench.toml").write_text(
        f'[telemetry]\nenabled = false\n[control]\nendpoint = "{ctl}"\n[socketcand]\nport = 0\n'
        f"[modbus]\nport = {ports['modbus']}\n[s7]\nport = {ports['s7']}\n"
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{ports["opcua"]}"\n[doip]\nenabled = false\n'
        "[hmi]\nenabled = false\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--config", str(tmp / "bench.toml"),
         "--timing-log", str(tmp / "t.bstl")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    seen: list[str] = []
    while not any(line.startswith("bench-server: ready") for line in seen[-1:]):
        seen.append(proc.stderr.readline())
        if not seen[-1] and proc.poll() is not None:
            pytest.fail(f"server exited {proc.returncode}: {''.join(seen)}")
    assert f"s7 iso-tcp://127.0.0.1:{ports['s7']}" in seen[-1]
    b = Bench(proc, ports, ctl)
    try:
        assert wait_for(lambda: b.status()["sim_time_s"] >= 0.5)
        yield b
    finally:
        with contextlib.suppress(Exception):
            b.request({"cmd": "stop"})
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert proc.returncode == 0, proc.stderr.read()


def s7_value(c: snap7.Client, name: str) -> float:
    """A tag's engineering value read at its documented S7 address."""
    t = TAGS[name]
    a = parse_address(DOC[name]["s7"], t.dtype)
    if a.size == 0:
        return float(c.db_read_bool(a.db, a.offset, a.bit))
    raw: float = struct.unpack(FMT[t.dtype], c.db_read(a.db, a.offset, a.size))[0]
    return raw * t.scale


def modbus_value(m: ModbusTcpClient, name: str) -> float:
    """The same tag over Modbus/TCP, decoded by the tag map."""
    t = TAGS[name]
    read = {
        Table.COIL: m.read_coils, Table.DISCRETE_INPUT: m.read_discrete_inputs,
        Table.HOLDING: m.read_holding_registers, Table.INPUT: m.read_input_registers,
    }  # fmt: skip
    r = read[t.table](t.address, count=t.width, device_id=1)
    assert not r.isError(), r
    words = (
        [int(b) for b in r.bits[:1]]
        if t.table in (Table.COIL, Table.DISCRETE_INPUT)
        else r.registers
    )
    return t.decode(words)


async def opcua_values(port: int) -> dict[str, float]:
    async with UaClient(f"opc.tcp://127.0.0.1:{port}", timeout=10) as cl:
        ns = await cl.get_namespace_index("urn:bench-server:plc")
        nodes = [cl.get_node(f"ns={ns};s={n}") for n in TAGS]
        return {n: float(v) for n, v in zip(TAGS, await cl.read_values(nodes), strict=True)}


def test_every_tag_reads_the_same_over_s7_modbus_and_opc_ua_in_one_cycle(bench: Bench) -> None:
    bench.request({"cmd": "pause"})
    try:
        t_s = bench.status()["sim_time_s"]
        time.sleep(0.2)  # OPC UA copies changed values every 10 ms
        c = bench.s7()
        with ModbusTcpClient("127.0.0.1", port=bench.ports["modbus"]) as m:
            s7 = {n: s7_value(c, n) for n in TAGS}
            mb = {n: modbus_value(m, n) for n in TAGS}
        ua = asyncio.run(opcua_values(bench.ports["opcua"]))
        c.disconnect()
        assert bench.status()["sim_time_s"] == t_s  # one cycle's values, all of them
    finally:
        bench.request({"cmd": "resume"})
    assert s7 == mb == ua
    assert s7["w_out_rad_s"] == pytest.approx(100.0, abs=2.0)  # the [start] operating point
    assert (s7["ready"], s7["running"], s7["mode"]) == (1.0, 1.0, 3.0)


def test_writes_that_the_tag_map_does_not_allow_are_refused_and_change_nothing(
    bench: Bench,
) -> None:
    c = bench.s7()
    plc = bench.status()["plc"]
    before, oil_set = plc["fieldbus"]["S7Endpoint"], plc["commands"]["oil_set_point_c"]
    cases = [  # (db, start, data, return code)
        (2, 0, struct.pack(">f", 0.0), 0x03),  # an actual value (read-only block)
        (3, 4, struct.pack(">H", 1), 0x03),  # the mode (status block)
        (1, 4, struct.pack(">f", 900.0), 0x03),  # output speed set point above its 600 max
        (1, 4, struct.pack(">f", float("nan")), 0x03),  # not a number
        (1, 0, b"\x40", 0x03),  # DB1.DBX0.6: a bit no tag owns
        (1, 1, b"\x00", 0x03),  # DB1.DBB1: a byte no tag owns
        (1, 6, b"\x00\x00", 0x07),  # the second half of DBD4
        (1, 4, b"\x43\x16", 0x07),  # the first half of DBD4
        (1, 12, struct.pack(">hh", 500, 0), 0x05),  # past DB1's end (14 bytes)
        (4, 0, b"\x00\x00", 0x0A),  # no DB4
    ]
    for db, start, data, code in cases:
        with pytest.raises(S7ProtocolError, match=f"\\(0x{code:02x}\\)"):
            c.db_write(db, start, bytearray(data))
    assert struct.unpack(">f", c.db_read(1, 4, 4))[0] == 100.0  # the set point stayed
    with pytest.raises(S7ProtocolError, match=r"\(0x05\)"):
        c.db_read(2, 52, 4)  # past DB2's end (54 bytes)
    with pytest.raises(S7ProtocolError, match=r"\(0x0a\)"):
        c.db_read(9, 0, 2)
    c.disconnect()
    after = bench.status()["plc"]
    assert after["commands"]["output_speed_set_rad_s"] == 100.0
    assert after["commands"]["oil_set_point_c"] == oil_set  # DBW12 of the write past the end
    refused = after["fieldbus"]["S7Endpoint"]["refused"]
    grown = {k: v - before["refused"].get(k, 0) for k, v in refused.items()}
    assert grown == {"0x03": 6, "0x05": 2, "0x07": 2, "0x0a": 2}
    assert after["fieldbus"]["S7Endpoint"]["writes"] == before["writes"]


class Raw:
    """An ISO-on-TCP connection by hand: TPKT + COTP, then S7 jobs as bytes."""

    def __init__(self, port: int) -> None:
        self.s = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.s.sendall(COTP_CR)
        assert self.recv()[5] == 0xD0  # connection confirm
        self.s.sendall(SETUP)
        assert self.recv()[7:9] == b"\x32\x03"

    def recv(self) -> bytes:
        head = self._exact(4)
        return head + self._exact(struct.unpack(">H", head[2:])[0] - 4)

    def _exact(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.s.recv(n - len(out))
            assert chunk, "connection closed"
            out += chunk
        return out

    def job(self, s7: bytes) -> bytes:
        """Send one S7 PDU; return the S7 PDU of the answer."""
        self.s.sendall(struct.pack(">BBH", 3, 0, 7 + len(s7)) + b"\x02\xf0\x80" + s7)
        return self.recv()[7:]


def item(word_len: int, count: int, db: int, bit_address: int, area: int = 0x84) -> bytes:
    return struct.pack(">BBBBHHB", 0x12, 0x0A, 0x10, word_len, count, db, area) + (
        bit_address.to_bytes(3, "big")
    )


def read_job(ref: int, *items: bytes) -> bytes:
    params = bytes((0x04, len(items))) + b"".join(items)
    return struct.pack(">BBHHHH", 0x32, 1, 0, ref, len(params), 0) + params


def test_raw_jobs_get_exact_answers(bench: Bench) -> None:
    raw = Raw(bench.ports["s7"])
    # DB3.DBW4 (mode, WORD) and DB3.DBX6.0 (ready, BIT) in one job
    answer = raw.job(read_job(7, item(0x04, 1, 3, 4 * 8), item(0x01, 1, 3, 6 * 8)))
    assert answer == bytes.fromhex("32030000 0007 0002 000b 0000 0402 ff040010 0003 ff030001 01")
    # a write to DB3 (read-only): return code 03
    params = bytes((0x05, 1)) + item(0x02, 2, 3, 0)
    data = bytes.fromhex("00040010 0001")
    job = struct.pack(">BBHHHH", 0x32, 1, 0, 8, len(params), len(data)) + params + data
    assert raw.job(job) == bytes.fromhex("32030000 0008 0002 0001 0000 0501 03")
    # an unknown area (markers), a timer, two bits at once: 0A, 06, 05
    assert raw.job(
        read_job(9, item(0x02, 2, 0, 0, area=0x83), item(0x1D, 1, 0, 0, area=0x1D),
                 item(0x01, 2, 3, 48))
    ) == bytes.fromhex("32030000 0009 0002 000c 0000 0403 0a000000 06000000 05000000")  # fmt: skip
    # no items, and lengths that do not add up: header error 85 00
    assert raw.job(read_job(10)) == bytes.fromhex("32020000000a000000008500")
    bad = read_job(11, item(0x02, 2, 3, 0))[:-1]
    assert raw.job(bad) == bytes.fromhex("32020000000b000000008500")
    raw.s.close()


def test_idle_connections_and_garbage_leave_it_answering(bench: Bench) -> None:
    idle = [socket.create_connection(("127.0.0.1", bench.ports["s7"])) for _ in range(200)]
    try:
        junk = socket.create_connection(("127.0.0.1", bench.ports["s7"]))
        junk.sendall(b"\xde\xad\xbe\xef" * 64)  # not TPKT: the server ends this connection
        junk.settimeout(10)
        with contextlib.suppress(ConnectionResetError):  # closed with our bytes unread: RST
            assert junk.recv(100) == b""
        raw = Raw(bench.ports["s7"])
        raw.s.sendall(b"\x03\x00\x00\x0a\x02\xf0\x80\x99\x99\x99")  # TPKT + COTP, no S7 PDU
        c = bench.s7()
        assert s7_value(c, "mode") == 3.0  # answered beside 200 idle connections
        c.disconnect()
        assert bench.status()["plc"]["fieldbus"]["S7Endpoint"]["connections"] >= 200
        junk.close()
        raw.s.close()
    finally:
        for s in idle:
            s.close()


def test_every_writable_tag_is_written_at_its_address(bench: Bench) -> None:
    values = {"power_on": 0.0, "pump_on": 0.0, "guard_closed": 0.0, "drives_enable": 0.0,
              "reset": 1.0, "heartbeat": 4242.0, "output_speed_set_rad_s": 123.25,
              "input_torque_set_nm": -37.5, "oil_set_point_c": 65.3, "estop": 1.0}  # fmt: skip
    assert set(values) == {n for n, t in TAGS.items() if t.writable}
    c = bench.s7()
    for name, v in values.items():
        t = TAGS[name]
        a = parse_address(DOC[name]["s7"], t.dtype)
        if a.size == 0:
            c.db_write_bool(a.db, a.offset, a.bit, bool(v))
        else:
            raw = v if t.dtype == "float32" else round(v / t.scale)
            c.db_write(a.db, a.offset, bytearray(struct.pack(FMT[t.dtype], raw)))
    commands = {}

    def applied() -> bool:
        commands.update(bench.status()["plc"]["commands"])
        return all(commands[n] == pytest.approx(v) for n, v in values.items())

    assert wait_for(applied), commands
    assert wait_for(lambda: s7_value(c, "oil_set_point_c") == pytest.approx(65.3))
    assert s7_value(c, "mode") == 5.0  # the e-stop latched
    c.disconnect()


def test_a_taken_port_stops_the_start_with_the_field_named(tmp_path: Path) -> None:
    plain = snap7.Server(log=False)  # python-snap7's own server (SO_REUSEPORT)
    port = free_port()
    plain.start_to("127.0.0.1", port)
    try:
        p = subprocess.run(
            [sys.executable, "-m", "bench_server", "run", "--no-opcua", "--modbus-port", "0",
             "--socketcand-port", "0", "--telemetry", f"tcp://127.0.0.1:{free_port()}",
             "--s7-port", str(port), "--no-doip", "--no-hmi",
             "--control", f"tcp://127.0.0.1:{free_port()}", "--duration", "1"],
            capture_output=True, text=True, timeout=120, cwd=tmp_path,
        )  # fmt: skip
    finally:
        plain.stop()
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines()[-1] == (
        f"bench-server: option --s7-port: s7.port: S7 (ISO-on-TCP) cannot listen on "
        f"127.0.0.1:{port}: address already in use"
    )
