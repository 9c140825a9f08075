"""Each impairment kind on a running ``bench-server run``, seen by a real client.

One server for the module (Modbus, OPC UA, socketcand, control on free loopback ports); each
test injects its fault over the control socket and clears it again.  Times are lower bounds
only (a delay can make an answer later, never earlier): nothing here depends on how fast the
machine is.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import socket
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

import can
import pytest
import snap7
from asyncua import Client
from pymodbus.client import ModbusTcpClient

from bench_server.benchmarks.common import control, free_port
from bench_server.io.can_e2e import crc8_sae_j1850
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

SPEEDS, PRESSURES_A = 0x181, 0x182  # 10 ms TCU frames; TCU_Speeds.Alive in bits 52..55


class Server:
    """A running server and its ports."""

    def __init__(self, proc: subprocess.Popen[str], ports: dict[str, int], ctl: str) -> None:
        self.proc, self.ports, self.ctl = proc, ports, ctl

    def request(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return control(self.ctl, cmd)

    def inject(self, **fault: Any) -> dict[str, Any]:
        rep = self.request({"cmd": "comm_fault", "fault": fault})
        assert rep["ok"], rep
        return rep["result"]

    def clear(self) -> None:
        assert self.request({"cmd": "comm_clear", "name": "*"})["ok"]

    def fault(self, name: str) -> dict[str, Any]:
        faults = self.request({"cmd": "status"})["result"]["faults"]["faults"]
        return next(f for f in reversed(faults) if f["name"] == name)


def start(tmp_path: Path, *extra: str) -> Server:
    ports = {k: free_port() for k in ("modbus", "opcua", "socketcand", "s7")}
    ctl = f"tcp://127.0.0.1:{free_port()}"
    cfg = tmp_path / "bench.toml"
    cfg.write_text(
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{ports["opcua"]}"\n'
        "[telemetry]\nenabled = false\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
         "--timing-log", str(tmp_path / "t.bstl"), "--control", ctl,
         "--modbus-port", str(ports["modbus"]), "--socketcand-port", str(ports["socketcand"]),
         "--s7-port", str(ports["s7"]), "--no-doip", "--no-hmi", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    seen = []
    while line := proc.stderr.readline():
        seen.append(line)
        if "ready" in line:
            return Server(proc, ports, ctl)
    proc.wait(10)
    pytest.fail(f"server exited {proc.returncode}: {''.join(seen)}")


def stop(s: Server) -> None:
    with contextlib.suppress(Exception):
        s.request({"cmd": "stop"})
    try:
        s.proc.wait(30)
    except subprocess.TimeoutExpired:
        s.proc.kill()
        s.proc.wait()
    assert s.proc.returncode == 0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start(tmp_path_factory.mktemp("faults"))
    try:
        yield s
    finally:
        stop(s)


@pytest.fixture
def bench(server: Server) -> Iterator[Server]:
    yield server
    server.clear()


def modbus(s: Server, timeout: float = 1.0) -> ModbusTcpClient:
    c = ModbusTcpClient("127.0.0.1", port=s.ports["modbus"], timeout=timeout, retries=0)
    assert c.connect()
    return c


def timed_read(c: ModbusTcpClient, count: int = 4) -> tuple[float, bool]:
    t = time.perf_counter()
    try:
        ok = not c.read_holding_registers(0, count=count).isError()
    except Exception:  # pymodbus: no response within the timeout
        ok = False
    return time.perf_counter() - t, ok


def test_modbus_delay_makes_every_answer_later(bench: Server) -> None:
    c = modbus(bench)
    try:
        bench.inject(endpoint="modbus", kind="delay", delay_ms=40.0, name="slow")
        times = [timed_read(c) for _ in range(5)]
    finally:
        c.close()
    assert all(ok for _, ok in times)
    assert min(t for t, _ in times) >= 0.039
    assert bench.fault("slow")["hits"] == 5


def test_modbus_loss_loses_exactly_the_requests_it_counts(bench: Server) -> None:
    c = modbus(bench, timeout=0.3)
    try:
        bench.inject(endpoint="modbus", kind="loss", direction="to_bench", probability=0.5,
                     name="lossy")  # fmt: skip
        results = [timed_read(c)[1] for _ in range(20)]
        lost = bench.fault("lossy")["hits"]
        bench.clear()
        assert timed_read(c)[1]  # the connection survived the losses
    finally:
        c.close()
    assert 0 < lost < 20
    assert results.count(False) == lost


def test_close_after_n_requests_serves_n_and_closes_on_the_next(bench: Server) -> None:
    c = modbus(bench)
    try:
        bench.inject(endpoint="modbus", kind="close", after_requests=3)
        results = [timed_read(c)[1] for _ in range(4)]
    finally:
        c.close()
    assert results == [True, True, True, False]


@pytest.mark.parametrize(("kind", "seen"), [("close", "eof"), ("reset", "reset")])
def test_close_and_reset_at_the_start_end_open_connections(
    bench: Server, kind: str, seen: str
) -> None:
    with socket.create_connection(("127.0.0.1", bench.ports["modbus"])) as sock:
        sock.sendall(bytes([0, 1, 0, 0, 0, 6, 1, 3, 0, 0, 0, 1]))
        assert len(sock.recv(64)) == 11  # served
        bench.inject(endpoint="modbus", kind=kind)
        sock.settimeout(10)
        try:
            got = "eof" if sock.recv(64) == b"" else "data"
        except ConnectionResetError:
            got = "reset"
    assert got == seen


def test_refuse_refuses_connections_until_it_ends(bench: Server) -> None:
    bench.inject(endpoint="modbus", kind="refuse", name="down")
    assert wait_for(lambda: bench.fault("down")["state"] == "active")
    time.sleep(0.1)  # the listener closes on the event loop after the cycle
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", bench.ports["modbus"]), timeout=5).close()
    bench.clear()

    def connects() -> bool:
        try:
            socket.create_connection(("127.0.0.1", bench.ports["modbus"]), timeout=5).close()
        except ConnectionRefusedError:
            return False
        return True

    assert wait_for(connects)


def test_stall_holds_answers_until_it_ends(bench: Server) -> None:
    c = modbus(bench, timeout=5.0)
    try:
        bench.inject(endpoint="modbus", kind="stall", duration_s=0.4)
        t, ok = timed_read(c)
    finally:
        c.close()
    assert ok
    assert t >= 0.3  # injected just before the request: most of the 0.4 s are left


def test_bandwidth_limits_the_bytes_per_second(bench: Server) -> None:
    c = modbus(bench, timeout=10.0)
    try:
        bench.inject(endpoint="modbus", kind="bandwidth", direction="to_client", bytes_per_s=100.0)
        times = [timed_read(c) for _ in range(3)]  # each answer: 7 + 2 + 8 bytes
    finally:
        c.close()
    assert all(ok for _, ok in times)
    assert min(t for t, _ in times) >= 17 / 100.0 - 0.002


def test_opcua_delay_makes_reads_later(bench: Server) -> None:
    async def go() -> list[float]:
        async with Client(f"opc.tcp://127.0.0.1:{bench.ports['opcua']}", timeout=10) as client:
            ns = await client.get_namespace_index("urn:bench-server:plc")
            node = client.get_node(f"ns={ns};s=w_out_rad_s")
            await node.read_value()
            bench.inject(endpoint="opcua", kind="delay", delay_ms=50.0)
            out = []
            for _ in range(3):
                t = time.perf_counter()
                await node.read_value()
                out.append(time.perf_counter() - t)
            return out

    assert min(asyncio.run(go())) >= 0.049


def test_s7_delay_makes_reads_later_and_the_connection_stays(bench: Server) -> None:
    c = snap7.Client()
    c.connect("127.0.0.1", 0, 1, bench.ports["s7"])  # through the fault layer's proxy
    try:
        c.db_read(3, 0, 6)
        bench.inject(endpoint="s7", kind="delay", delay_ms=50.0, name="slow_s7")
        times = []
        for _ in range(3):
            t = time.perf_counter()
            assert len(c.db_read(2, 0, 16)) == 16
            times.append(time.perf_counter() - t)
        hits = bench.fault("slow_s7")["hits"]
        bench.clear()
        assert c.db_read(3, 4, 2) == b"\x00\x03"  # running, on the same connection
    finally:
        c.disconnect()
    assert min(times) >= 0.049
    assert hits == 3


@contextlib.contextmanager
def can_client(s: Server) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=s.ports["socketcand"],
                  channel="vcan0")  # fmt: skip
    try:
        assert wait_for(lambda: bus.recv(0.05) is not None)  # raw mode is on: frames flow
        yield bus
    finally:
        bus.shutdown()


def frames(bus: can.BusABC, seconds: float) -> list[can.Message]:
    while bus.recv(0.0) is not None:
        pass
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
    return out


def alive(msgs: list[can.Message]) -> list[int]:
    return [m.data[6] >> 4 for m in msgs if m.arbitration_id == SPEEDS and len(m.data) == 8]


def steps(msgs: list[can.Message]) -> set[int]:
    """The alive counter's steps between successive TCU_Speeds frames."""
    return {(b - a) % 16 for a, b in itertools.pairwise(alive(msgs))}


def test_socketcand_loss_loses_the_bridge_s_frames(bench: Server) -> None:
    with can_client(bench) as bus:
        assert frames(bus, 0.3)
        bench.inject(endpoint="socketcand", kind="loss", direction="to_client")
        time.sleep(0.1)
        assert frames(bus, 0.5) == []
        bench.clear()
        assert wait_for(lambda: bool(frames(bus, 0.1)))


@pytest.mark.parametrize(
    ("fault", "check"),
    [
        (
            {"kind": "drop"},
            lambda ms: (
                SPEEDS not in {m.arbitration_id for m in ms}
                and PRESSURES_A in {m.arbitration_id for m in ms}
            ),
        ),
        (
            {"kind": "duplicate"},
            lambda ms: steps(ms) == {0, 1},
        ),
        ({"kind": "freeze_counter"}, lambda ms: len(set(alive(ms))) == 1),
        (
            {"kind": "skip_counter", "probability": 1.0},
            lambda ms: 1 not in steps(ms),
        ),
        (
            {"kind": "wrong_dlc", "dlc": 4},
            lambda ms: {len(m.data) for m in ms if m.arbitration_id == SPEEDS} == {4},
        ),
    ],
    ids=["drop", "duplicate", "freeze_counter", "skip_counter", "wrong_dlc"],
)
def test_can_faults_on_one_frame_id(bench: Server, fault: dict[str, Any], check: Any) -> None:
    with can_client(bench) as bus:
        bench.inject(endpoint="can", frame_ids=[SPEEDS], **fault)
        time.sleep(0.05)
        got = frames(bus, 0.5)
    assert len(alive(got)) >= 5 or fault["kind"] in ("drop", "wrong_dlc")
    assert check(got), [(hex(m.arbitration_id), m.data.hex()) for m in got[:20]]


def test_can_delay_holds_a_frame_id_back_by_whole_cycles(bench: Server) -> None:
    """TCU_Speeds 30 ms late, against TCU_Pressures_A, sent in the same cycles (every 10 ms).

    Undelayed, one Pressures_A frame comes between two Speeds frames.  Held 30 cycles, the
    first late Speeds frame comes after three more Pressures_A frames: 4 between, once; then
    one again (the order of sends on the bus, which no wake-up latency changes).
    """
    with can_client(bench) as bus:
        got = frames(bus, 0.2)
        bench.inject(endpoint="can", kind="delay", frame_ids=[SPEEDS], delay_ms=30.0)
        end = time.monotonic() + 0.4  # what came meanwhile is still in the client's buffer
        while time.monotonic() < end:
            if (m := bus.recv(0.05)) is not None:
                got.append(m)
    between, runs = 0, []
    for m in got:
        if m.arbitration_id == PRESSURES_A:
            between += 1
        elif m.arbitration_id == SPEEDS:
            runs.append(between)
            between = 0
    runs = runs[1:]  # before the first Speeds frame: not a whole run
    assert len(runs) > 20
    assert sorted(set(runs)) == [1, 4], runs
    assert runs.count(4) == 1
    assert steps(got) == {1}  # nothing lost, nothing reordered


def test_corrupt_crc_breaks_the_checksum_the_tester_checks(bench: Server) -> None:
    def crc_ok(m: can.Message) -> bool:
        data = bytes(m.data)
        zeroed = data[:7] + b"\x00"  # TCU_Speeds.Checksum: byte 7
        return crc8_sae_j1850(zeroed + SPEEDS.to_bytes(2, "big")) == data[7]

    with can_client(bench) as bus:
        before = [m for m in frames(bus, 0.3) if m.arbitration_id == SPEEDS]
        bench.inject(endpoint="can", kind="corrupt_crc", frame_ids=[SPEEDS])
        time.sleep(0.05)
        after = [m for m in frames(bus, 0.3) if m.arbitration_id == SPEEDS]
    assert before
    assert after
    assert all(crc_ok(m) for m in before)
    assert not any(crc_ok(m) for m in after)


def test_bus_off_silences_the_bench_and_babble_sends_what_it_counts(bench: Server) -> None:
    with can_client(bench) as bus:
        bench.inject(endpoint="can", kind="bus_off")
        time.sleep(0.05)
        assert frames(bus, 0.4) == []
        bench.clear()
        bench.inject(endpoint="can", kind="babble", load=0.05, babble_id=0x001, name="babbler",
                     duration_s=0.5)  # fmt: skip
        got = frames(bus, 1.5)
    babbled = [m for m in got if m.arbitration_id == 0x001]
    f = bench.fault("babbler")
    assert f["state"] == "ended"
    assert len(babbled) == f["hits"]
    assert f["hits"] >= 90  # 0.05 * 500 kbit/s / 125 bit = 200 frames/s for 0.5 s of cycles


def test_to_bench_drop_keeps_command_frames_from_the_tcu(bench: Server) -> None:
    def rx_ok() -> int:
        return int(bench.request({"cmd": "status"})["result"]["can"]["matrix"]["rx_ok"])

    frame = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    with can_client(bench) as bus:
        bench.inject(endpoint="can", kind="drop", direction="to_bench", frame_ids=[0x201],
                     name="cut")  # fmt: skip
        n0 = rx_ok()
        bus.send(frame)
        time.sleep(0.2)
        assert bench.fault("cut")["hits"] == 1
        assert rx_ok() == n0
        counters = bench.request({"cmd": "status"})["result"]["can"]["matrix"]
        bench.clear()
        bus.send(frame)  # not dropped now: checked (and refused for its zero checksum)
        assert wait_for(lambda: bench.request({"cmd": "status"})["result"]["can"]["matrix"]
                        != counters)  # fmt: skip


def uds_time(bus: can.BusABC, timeout: float = 1.0) -> float | None:
    """TesterPresent as one ISO-TP single frame; seconds to the response, None if none."""
    while bus.recv(0.0) is not None:
        pass
    t0 = time.perf_counter()
    bus.send(can.Message(arbitration_id=0x7E1, data=b"\x02\x3e\x00\x00\x00\x00\x00\x00",
                         is_extended_id=False))  # fmt: skip
    end = t0 + timeout
    while (left := end - time.perf_counter()) > 0:
        m = bus.recv(left)
        if m is not None and m.arbitration_id == 0x7E9:
            assert bytes(m.data[:2]) == b"\x02\x7e"
            return time.perf_counter() - t0
    return None


def test_uds_delay_and_loss(bench: Server) -> None:
    with can_client(bench) as bus:
        assert uds_time(bus) is not None
        bench.inject(endpoint="uds", kind="delay", delay_ms=100.0)
        delayed = [uds_time(bus) for _ in range(3)]
        bench.clear()
        bench.inject(endpoint="uds", kind="loss")
        lost = uds_time(bus, timeout=0.5)
    assert all(t is not None and t >= 0.099 for t in delayed), delayed
    assert lost is None


def test_a_live_fault_for_an_unknown_endpoint_or_kind_is_refused(bench: Server) -> None:
    rep = bench.request({"cmd": "comm_fault", "fault": {"endpoint": "can", "kind": "stall"}})
    assert rep == {"ok": False, "error": rep["error"]}
    assert rep["error"].startswith("request: fault: can has no fault kind 'stall'; kinds: drop,")
    rep = bench.request({"cmd": "comm_clear", "name": "nothing"})
    assert rep["ok"] is False
    assert "no pending or active fault 'nothing'" in rep["error"]


def test_a_scheduled_fault_starts_and_ends_on_its_triggers(tmp_path: Path) -> None:
    sched = tmp_path / "faults.toml"
    sched.write_text(
        '[[fault]]\nname = "in fourth"\nendpoint = "modbus"\nkind = "delay"\ndelay_ms = 30.0\n'
        'when = "gear = 4"\nuntil = "gear = 5"\n'
    )
    s = start(tmp_path, "--faults", str(sched))
    try:
        assert s.fault("in fourth")["state"] == "pending"
        c = modbus(s)
        try:
            assert timed_read(c)[0] < 5.0  # answered (the fault is not active)
            assert s.request({"cmd": "set_param", "name": "gear", "value": "4"})["ok"]
            assert wait_for(lambda: s.fault("in fourth")["state"] == "active")
            t, ok = timed_read(c)
            assert ok
            assert t >= 0.029
            assert s.request({"cmd": "set_param", "name": "gear", "value": "5"})["ok"]
            assert wait_for(lambda: s.fault("in fourth")["state"] == "ended")
        finally:
            c.close()
        f = s.fault("in fourth")
        assert f["t_start_s"] < f["t_end_s"]
        assert f["hits"] >= 1
    finally:
        stop(s)


def recorded_alive(tmp_path: Path, name: str, *extra: str) -> list[int]:
    """Run the server for 1.5 s with a recording; the alive counters of the TCU_Speeds it sent."""
    sched = tmp_path / "drop.toml"
    sched.write_text(
        'seed = 1\n[[fault]]\nendpoint = "can"\nkind = "drop"\nframe_ids = [0x181]\n'
        "probability = 0.3\nstart_s = 0.2\nstop_s = 1.2\n"
    )
    rec = tmp_path / name
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--faults", str(sched), "--duration", "1.5",
         "--record", str(rec), "--control", "tcp://127.0.0.1:*", "--modbus-port", "0",
         "--socketcand-port", "0", "--no-opcua", "--telemetry", "tcp://127.0.0.1:*", *extra],
        capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with can.ASCReader(str(rec / "can.asc")) as reader:
        return [m.data[6] >> 4 for m in reader if m.arbitration_id == SPEEDS]


def test_the_same_seed_gives_the_same_run_and_another_seed_another(tmp_path: Path) -> None:
    a = recorded_alive(tmp_path, "a")
    b = recorded_alive(tmp_path, "b")
    c = recorded_alive(tmp_path, "c", "--fault-seed", "2")
    assert a == b
    assert a != c
    gaps = sum((y - x - 1) % 16 for x, y in itertools.pairwise(a))
    assert gaps == 150 - len(a)  # 1.5 s of 10 ms frames: every missing one is a counter gap
    assert 10 < gaps < 50  # 0.3 of the 100 frames in the window, +-4 sigma
