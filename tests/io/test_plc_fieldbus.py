"""The bench PLC through the running server: real clients (pymodbus, asyncua, mbpoll) on loopback.

Each test starts ``bench-server run`` as a user would, with a tag map from configuration,
and drives the PLC scenarios (set points, ranges, watchdog, e-stop, guard) over the wire.

No test counts on the wall clock: they wait for a condition (30 s deadline), and where a
duration matters (the watchdog's timeout, "not applied after a while") they measure it on
the cycle's own clock, the ``sim_time_s`` of the ``status`` command, which advances by one
cycle per executed cycle however busy the machine is.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import socket
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

import pytest
from asyncua import Client, ua
from pymodbus.client import ModbusTcpClient
from pymodbus.pdu import ExceptionResponse

from bench_server.benchmarks.common import control, free_ports
from bench_server.config import load_config
from bench_server.config.plc import DEFAULT_TAG_MAP
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

UNIT = 1
MODE_RUNNING, MODE_FAULT, MODE_ESTOP, MODE_READY = 3, 4, 5, 2
CYCLE_S = 1e-3  # one cycle of the cycle clock (the plant's ``cycle_s``)


class Bench:
    """A running ``bench-server run`` and the addresses of its endpoints."""

    def __init__(self, proc: subprocess.Popen[str], modbus: int, opcua: int, control: str):
        self.proc, self.modbus_port, self.opcua_port, self.control = proc, modbus, opcua, control

    def request(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return control(self.control, cmd)

    def status(self) -> dict[str, Any]:
        """The ``status`` result, taken between two cycles."""
        return self.request({"cmd": "status"})["result"]

    def sim_time(self) -> float:
        return float(self.status()["sim_time_s"])

    def run_for(self, seconds: float) -> None:
        """Return once the cycle has run ``seconds`` of its own time from now."""
        t0 = self.sim_time()
        assert wait_for(lambda: self.sim_time() >= t0 + seconds), f"cycle stuck at {t0} s"

    def applied(self, name: str, value: float) -> float:
        """Wait until the PLC command ``name`` holds ``value``; return the cycle time then."""
        seen: list[float] = []

        def check() -> bool:
            st = self.status()
            seen[:] = [st["sim_time_s"]]
            return bool(st["plc"]["commands"][name] == value)

        assert wait_for(check), f"{name} = {value} never reached the PLC"
        return seen[0]


@contextlib.contextmanager
def bench(
    tmp_path: Path,
    *,
    tag_map: str | None = None,
    opcua: bool = False,
    plc: str = "",
    settle: bool = True,
) -> Iterator[Bench]:
    """Start the server with Modbus (and OPC UA) on free loopback ports; stop it after.

    Modbus listens on port 0 and the fixture reads the port from the server's start lines: a
    port picked free beforehand can be taken meanwhile (a CI run lost one that way).
    """
    opcua_port, control_port = free_ports(2)
    control = f"tcp://127.0.0.1:{control_port}"
    lines = [
        "[telemetry]", "enabled = false",
        "[control]", f'endpoint = "{control}"',
        "[socketcand]", "port = 0",
        "[modbus]", "port = 0",
        "[opcua]", f"enabled = {'true' if opcua else 'false'}",
        f'endpoint = "opc.tcp://127.0.0.1:{opcua_port}"',
        "[plc]", plc,
    ]  # fmt: skip
    if tag_map is not None:
        (tmp_path / "map.toml").write_text(tag_map)
        lines.append('tag_map_file = "map.toml"')
    cfg = tmp_path / "bench.toml"
    cfg.write_text("\n".join(lines) + "\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
         "--timing-log", str(tmp_path / "t.bstl")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    want = "opcua" if opcua else "modbus"
    seen = []
    modbus_port = 0
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen.append(line)
        if not line and proc.poll() is not None:
            pytest.fail(f"server exited {proc.returncode}: {''.join(seen)}")
        words = line.split()
        if words[1:3] == ["modbus", "yes"]:  # "modbus yes tcp://127.0.0.1:PORT unit 1, ..."
            modbus_port = int(words[3].rsplit(":", 1)[1])
        if words[1:2] == [want]:
            break
    assert modbus_port, "".join(seen)
    b = Bench(proc, modbus_port, opcua_port, control)
    try:
        if settle:  # the output speed controller's start transient: up to ~1.2 rad/s, over
            # by ~0.25 s of cycle time; w_out starts at 100, so wait on the cycle clock first
            assert wait_for(lambda: b.sim_time() >= 1.0)
            with ModbusTcpClient("127.0.0.1", port=modbus_port) as c:
                assert wait_for(lambda: abs(actual(c)["w_out"] - 100.0) < 0.2)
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


def f32(c: ModbusTcpClient, regs: list[int], order: str = "big") -> float:
    return float(c.convert_from_registers(regs, c.DATATYPE.FLOAT32, word_order=order))  # type: ignore[arg-type]


def actual(c: ModbusTcpClient) -> dict[str, float]:
    r = c.read_input_registers(0, count=12, device_id=UNIT)
    assert not r.isError(), r
    regs = r.registers
    return {
        "w_in": f32(c, regs[0:2]),
        "w_out": f32(c, regs[2:4]),
        "status": regs[9],
        "fault": regs[10],
        "mode": regs[11],
    }


def write_f32(c: ModbusTcpClient, address: int, value: float) -> Any:
    regs = c.convert_to_registers(value, c.DATATYPE.FLOAT32, word_order="big")
    return c.write_registers(address, regs, device_id=UNIT)


def test_modbus_set_point_ranges_and_refusals(tmp_path: Path) -> None:
    with bench(tmp_path) as b, ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
        a = actual(c)
        assert a["mode"] == MODE_RUNNING  # the [start] state: drives on, 100 rad/s in 3rd
        assert a["w_out"] == pytest.approx(100.0, abs=1.0)
        assert a["status"] & 0x03 == 0x03  # ready + running
        # a set point within range is applied at a cycle boundary and ramped by the PLC
        assert not write_f32(c, 1, 150.0).isError()
        assert wait_for(lambda: abs(actual(c)["w_out"] - 150.0) < 1.0)
        back = c.read_holding_registers(1, count=2, device_id=UNIT)
        assert f32(c, back.registers) == 150.0
        # out of range: exception 03 and not applied
        r = write_f32(c, 1, 900.0)
        assert isinstance(r, ExceptionResponse)
        assert r.exception_code == 0x03
        b.run_for(0.3)  # at 200 rad/s^2 an applied 900 would have moved w_out by 60 rad/s
        assert f32(c, c.read_holding_registers(1, count=2, device_id=UNIT).registers) == 150.0
        assert actual(c)["w_out"] == pytest.approx(150.0, abs=1.0)
        # half of a float32 set point, an unmapped holding register, an unmapped coil: 02
        for r in (
            c.write_register(2, 0, device_id=UNIT),
            c.write_register(40, 1, device_id=UNIT),
            c.write_coil(30, True, device_id=UNIT),
        ):
            assert isinstance(r, ExceptionResponse)
            assert r.exception_code == 0x02
        # another unit id: 0x0B (gateway target failed to respond)
        r = c.read_input_registers(0, count=2, device_id=7)
        assert isinstance(r, ExceptionResponse)
        assert r.exception_code == 0x0B
        st = b.request({"cmd": "status"})["result"]["plc"]
        assert st["commands"]["output_speed_set_rad_s"] == 150.0
        assert st["fieldbus"]["ModbusEndpoint"]["exceptions"] == 5  # the five refusals above


def test_heartbeat_watchdog_safe_stop_and_restart(tmp_path: Path) -> None:
    with bench(tmp_path) as b, ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
        beat = [1]

        def heartbeat() -> None:
            beat[0] += 1
            assert not c.write_register(0, beat[0] & 0xFFFF, device_id=UNIT).isError()

        timeout = load_config().plc.heartbeat_timeout_s
        heartbeat()  # the automation announces itself: the watchdog is armed from now on
        for _ in range(round(1.2 * timeout / 0.1)):  # a beat every 0.1 s for longer than 1 s
            b.run_for(0.1)
            heartbeat()
        a = actual(c)
        assert a["mode"] == MODE_RUNNING
        assert a["status"] & 0x40  # heartbeat ok
        # automation hangs after one last beat: the cycle clock brackets when the PLC saw it
        t_lo = b.sim_time()
        heartbeat()
        t_hi = b.applied("heartbeat", beat[0] & 0xFFFF)
        samples: list[tuple[float, str]] = []

        def faulted() -> bool:
            st = b.status()
            samples.append((st["sim_time_s"], st["plc"]["mode"]))
            return bool(st["plc"]["mode"] == "FAULT")

        assert wait_for(faulted), samples[-5:]
        # RUNNING until the timeout has passed on the cycle clock, FAULT from one scan after
        # it (a status shows the scan of the cycle before its sim_time_s)
        eps = 1e-6
        assert all(m == "RUNNING" for t, m in samples if t <= t_lo + timeout - eps), samples
        assert all(m == "FAULT" for t, m in samples if t > t_hi + timeout + CYCLE_S + eps)
        assert samples[-1][0] > t_lo + timeout
        a = actual(c)
        assert a["mode"] == MODE_FAULT
        assert a["fault"] == 8  # HEARTBEAT, latched
        assert not a["status"] & 0x40
        # safe stop: output speed ramps to zero, then the drives switch off
        assert wait_for(lambda: abs(actual(c)["w_out"]) < 5.0)
        st = b.request({"cmd": "status"})["result"]
        assert st["inputs"]["input_torque_nm"] == 0.0
        # restart: beat again, enable off, a reset edge, enable on
        heartbeat()
        assert not c.write_coil(3, False, device_id=UNIT).isError()
        assert not c.write_coil(5, True, device_id=UNIT).isError()
        heartbeat()
        assert wait_for(lambda: (heartbeat(), actual(c)["mode"] == MODE_READY)[1])
        assert actual(c)["fault"] == 0
        assert not c.write_coils(3, [True, False, False], device_id=UNIT).isError()
        heartbeat()
        assert not write_f32(c, 1, 80.0).isError()
        assert wait_for(lambda: (heartbeat(), abs(actual(c)["w_out"] - 80.0) < 1.0)[1])
        assert actual(c)["mode"] == MODE_RUNNING


def test_estop_latches_and_guard_opening_faults(tmp_path: Path) -> None:
    with bench(tmp_path) as b, ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
        assert not c.write_coil(4, True, device_id=UNIT).isError()  # e-stop
        assert wait_for(lambda: actual(c)["mode"] == MODE_ESTOP)
        assert actual(c)["fault"] == 1
        assert not c.read_discrete_inputs(0, count=2, device_id=UNIT).bits[1]  # not running
        assert not c.write_coil(4, False, device_id=UNIT).isError()
        b.applied("estop", False)
        b.run_for(0.2)
        assert actual(c)["mode"] == MODE_ESTOP  # released, but latched until a reset
        assert not c.write_coils(3, [False, False, True], device_id=UNIT).isError()
        assert wait_for(lambda: actual(c)["mode"] == MODE_READY)
        assert not c.write_coils(3, [True, False, False], device_id=UNIT).isError()
        assert wait_for(lambda: actual(c)["mode"] == MODE_RUNNING)
        assert not c.write_coil(2, False, device_id=UNIT).isError()  # guard opened
        assert wait_for(lambda: actual(c)["mode"] == MODE_FAULT)
        assert actual(c)["fault"] == 7
        st = b.request({"cmd": "status"})["result"]["plc"]
        assert (st["mode"], st["fault"]) == ("FAULT", "GUARD_OPEN")


def test_opcua_reads_writes_and_refusals_on_the_same_tags(tmp_path: Path) -> None:
    async def session(b: Bench) -> dict[str, Any]:
        out: dict[str, Any] = {}
        async with Client(f"opc.tcp://127.0.0.1:{b.opcua_port}", timeout=10) as cl:
            ns = await cl.get_namespace_index("urn:bench-server:plc")
            node = lambda name: cl.get_node(ua.NodeId(name, ns))  # noqa: E731
            out["w_out"] = await node("w_out_rad_s").read_value()
            out["mode"] = await node("mode").read_value()
            out["running"] = await node("running").read_value()
            out["oil_type"] = await node("oil_temperature_c").read_data_type_as_variant_type()
            seen: list[float] = []

            class Handler:
                def datachange_notification(self, _node: Any, val: Any, _data: Any) -> None:
                    seen.append(float(val))

            sub = await cl.create_subscription(20, Handler())
            await sub.subscribe_data_change(node("w_out_rad_s"))
            sp = node("output_speed_set_rad_s")
            t_write = b.sim_time()
            await sp.write_value(ua.Variant(130.0, ua.VariantType.Float))
            for target, value in (
                (sp, ua.Variant(601.0, ua.VariantType.Float)),  # above max 600
                (node("w_out_rad_s"), ua.Variant(1.0, ua.VariantType.Float)),  # read-only
                (sp, ua.Variant(130.0, ua.VariantType.Double)),  # wrong type
            ):
                try:
                    await target.write_value(value)
                    out.setdefault("codes", []).append("Good")
                except ua.UaStatusCodeError as err:
                    out.setdefault("codes", []).append(type(err).__name__)  # one class per code
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 30.0  # 1.5 s of cycle time to settle, then the last
            while loop.time() < deadline:  # notification of it (a deadline, not a threshold)
                if b.sim_time() >= t_write + 1.5 and seen and abs(seen[-1] - 130.0) < 1.0:
                    break
                await asyncio.sleep(0.02)
            await sub.delete()
            out["notified"] = seen
            out["w_out_after"] = await node("w_out_rad_s").read_value()
            out["sp_after"] = await sp.read_value()
        return out

    with bench(tmp_path, opcua=True) as b, ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
        res = asyncio.run(session(b))
        assert res["w_out"] == pytest.approx(100.0, abs=1.0)
        assert (res["mode"], res["running"]) == (MODE_RUNNING, True)
        assert res["oil_type"] == ua.VariantType.Double  # scaled int16: the engineering value
        assert res["codes"] == ["BadOutOfRange", "BadUserAccessDenied", "BadTypeMismatch"]
        assert res["sp_after"] == 130.0
        assert res["w_out_after"] == pytest.approx(130.0, abs=1.0)
        # a subscription sees the output speed ramp from 100 towards 130 rad/s: values on
        # the way (the ramp takes 0.15 s; the first publish may already be one), then 130
        notified = res["notified"]
        assert min(notified) < 125.0
        assert any(101.0 < v < 129.0 for v in notified), notified
        assert notified[-1] == pytest.approx(130.0, abs=1.0)
        # the OPC UA write went through the same PLC command the Modbus map shows
        regs = c.read_holding_registers(1, count=2, device_id=UNIT).registers
        assert f32(c, regs) == 130.0
        fb = b.request({"cmd": "status"})["result"]["plc"]["fieldbus"]["OpcUaEndpoint"]
        assert (fb["writes"], fb["refused"]) == (1, 3)


MBPOLL = shutil.which("mbpoll")
needs_mbpoll = pytest.mark.skipif(
    MBPOLL is None, reason="mbpoll not installed (make test installs it with apt when root)"
)


def mbpoll(port: int, *args: str) -> list[str]:
    assert MBPOLL is not None
    p = subprocess.run(
        [MBPOLL, "-m", "tcp", "-p", str(port), "-a", str(UNIT), "-1", "-o", "2", *args,
         "127.0.0.1"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    return [ln for ln in (p.stdout + p.stderr).splitlines() if ln.startswith("[")] or [
        f"rc {p.returncode}: {p.stdout} {p.stderr}"
    ]


def mbpoll_write(port: int, *args: str) -> subprocess.CompletedProcess[str]:
    assert MBPOLL is not None
    return subprocess.run(
        [MBPOLL, "-m", "tcp", "-p", str(port), "-a", str(UNIT), "-1", "-o", "2", *args],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip


def values(lines: list[str]) -> dict[int, float]:
    out = {}
    for ln in lines:
        ref, _, val = ln.partition(":")
        out[int(ref.strip("[]"))] = float(val.split()[0])
    return out


@needs_mbpoll
def test_mbpoll_float32_both_word_orders_and_one_based(tmp_path: Path) -> None:
    # the shipped map plus the ramped speed set point in little-endian word order
    extra = """
[tags.speed_sp_rad_s]
table = "input"
address = 40
type = "float32"
word_order = "little"
description = "ramped output speed set point, low word first"
"""
    tag_map = DEFAULT_TAG_MAP.read_text() + extra
    with bench(tmp_path, tag_map=tag_map) as b:
        port = b.modbus_port
        big = values(mbpoll(port, "-0", "-B", "-t", "3:float", "-r", "2", "-c", "1"))
        little = values(mbpoll(port, "-0", "-t", "3:float", "-r", "40", "-c", "1"))
        assert big[2] == pytest.approx(100.0, abs=1.0)  # measured output speed
        assert little[40] == pytest.approx(100.0, abs=1e-3)  # ramped set point, low word first
        wrong = values(mbpoll(port, "-0", "-t", "3:float", "-r", "2", "-c", "1"))
        assert wrong[2] != pytest.approx(100.0, abs=1.0)  # the other order reads garbage
        # 1-based references (mbpoll's default) are the 0-based map + 1
        one = values(mbpoll(port, "-B", "-t", "3:float", "-r", "3", "-c", "1"))
        assert one[3] == pytest.approx(big[2], abs=1.0)
        # writes: a float32 set point in range, one out of range (exception 03)
        ok = mbpoll_write(port, "-0", "-B", "-t", "4:float", "-r", "1", "127.0.0.1", "120.5")
        assert ok.returncode == 0, ok.stdout + ok.stderr
        bad = mbpoll_write(port, "-0", "-B", "-t", "4:float", "-r", "1", "127.0.0.1", "999")
        assert bad.returncode != 0
        assert "Illegal data value" in bad.stdout + bad.stderr
        b.applied("output_speed_set_rad_s", 120.5)
        sp = values(mbpoll(port, "-0", "-B", "-t", "4:float", "-r", "1", "-c", "1"))
        assert sp[1] == 120.5
        st = b.request({"cmd": "status"})["result"]["plc"]["commands"]
        assert st["output_speed_set_rad_s"] == 120.5
        coils = values(mbpoll(port, "-0", "-t", "0", "-r", "0", "-c", "4"))
        assert coils == {0: 1.0, 1: 1.0, 2: 1.0, 3: 1.0}  # power, pump, guard, drives
        assert json.dumps(st)


def test_clutch_pressures_are_bench_measurements_on_the_map(tmp_path: Path) -> None:
    with bench(tmp_path) as b, ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
        regs = c.read_input_registers(12, count=12, device_id=UNIT).registers
        p = {e: f32(c, regs[2 * i : 2 * i + 2]) for i, e in enumerate(ELEMENTS)}
        status = b.request({"cmd": "status"})["result"]
        hold = status["inputs"]["pressure_command_bar"]
        engaged = {e for e, v in hold.items() if v > 0}
        assert engaged == {"B05", "B06", "K81"}  # 3rd gear from [start]
        for e in ELEMENTS:  # the plant's actuator pressures, not the commands
            if e in engaged:
                assert p[e] == pytest.approx(hold[e], abs=0.3)
            else:
                assert p[e] < 1.0


ELEMENTS = ("B08", "B05", "B06", "K81", "K38", "K27")


def test_heartbeat_always_watched_faults_a_bench_without_automation(tmp_path: Path) -> None:
    with (
        bench(tmp_path, plc='heartbeat_arm = "always"', settle=False) as b,
        ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c,
    ):
        assert wait_for(lambda: actual(c)["mode"] == MODE_FAULT, 5.0)
        assert actual(c)["fault"] == 8


def test_bad_modbus_input_does_not_stall_the_cycle(tmp_path: Path) -> None:
    with bench(tmp_path) as b:
        before = b.request({"cmd": "status"})["result"]["executed_cycles"]
        idle = [socket.create_connection(("127.0.0.1", b.modbus_port)) for _ in range(100)]
        for payload in (
            b"\xff" * 300,
            b"\x00\x01\x00",
            b"\x00\x01\x00\x00\x00\x06\x01\x03\x00\x00\x00\x7e",
        ):
            with socket.create_connection(("127.0.0.1", b.modbus_port), timeout=5) as s:
                s.sendall(payload)
                with contextlib.suppress(TimeoutError, ConnectionError):
                    s.recv(256)  # an exception response or a closed connection
        with ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
            assert actual(c)["mode"] == MODE_RUNNING
        # the cycle keeps executing with the idle connections still open (a blocked endpoint
        # would stop it; how fast it runs meanwhile is for `bench-server bench modbus`)
        assert wait_for(lambda: b.status()["executed_cycles"] >= before + 500)
        with ModbusTcpClient("127.0.0.1", port=b.modbus_port) as c:
            assert not write_f32(c, 1, 110.0).isError()  # and the endpoint still serves
            b.applied("output_speed_set_rad_s", 110.0)
            assert wait_for(lambda: abs(actual(c)["w_out"] - 110.0) < 1.0)
        for s in idle:
            s.close()
