"""The server around its plant: fixed work order, control semantics, real runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import zmq

from bench_server.app import run_server
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.io.control import InjectFault, Pause, Reset, Resume, SetParam
from bench_server.plant.ports import PlantInputs, PlantOutputs
from bench_server.runtime.timing_log import read_log
from tests.helpers.bench import HandBench

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams


@pytest.fixture(scope="module")
def params() -> BenchParams:
    return load_bench_params(load_config())


@dataclass
class TwinPlant:
    """In-memory plant that records what it is asked (unit tests only)."""

    calls: list[str]
    fail_at: int | None = None
    steps: int = 0
    inputs: list[PlantInputs] = field(default_factory=list)

    def reset(
        self, gear: str | None = None, w_out_rad_s: float = 0.0, pressure_bar: float = 10.0
    ) -> None:
        self.calls.append(f"reset:{gear}")

    def step(self, inputs: PlantInputs) -> PlantOutputs:
        self.calls.append(f"step:{inputs.input_torque_set_nm:g}")
        self.inputs.append(inputs)
        self.steps += 1
        if self.fail_at is not None and self.steps == self.fail_at:
            raise RuntimeError("plant exploded")
        n = len(inputs.valve_command_ma)
        return PlantOutputs(
            self.steps * 1e-3,
            (0.0,) * 8,
            1.0,
            1.0,
            0.0,
            0.0,
            (0.0,) * n,
            ("S1",) * n,
            (0.0,) * n,
            (0.0,) * n,
            0.0,
            0.0,
        )


class RecordingPublisher:
    def __init__(self, calls: list[str]) -> None:
        self.calls = calls
        self.sent = self.drops = 0

    def publish(self, topic: bytes, payload: dict) -> bool:
        self.calls.append(f"publish:{topic.decode()}")
        json.dumps(payload)
        self.sent += 1
        return True


def test_work_order_inbox_then_plant_then_publish(params: BenchParams) -> None:
    import asyncio

    calls: list[str] = []
    server = HandBench(load_config(), params, TwinPlant(calls), publisher=RecordingPublisher(calls))
    loop = asyncio.new_event_loop()
    fut = loop.create_future()
    server.control.inbox._queue.append(
        (SetParam(cmd="set_param", name="input_torque_nm", value=80.0), fut)
    )
    calls.clear()
    server.cycle(0)  # index 0 publishes a plant message (decimation 10)
    # the request reached the PLC before its scan; the plant stepped; telemetry came last
    assert fut.result()["plc"]["commands"]["input_torque_set_nm"] == 80.0
    assert calls == ["step:50", "publish:plant"]  # first scan at t = 0: no ramp time yet
    calls.clear()
    server.cycle(1)  # no request, no plant message at index 1
    ramp = load_config().plc.torque_ramp_nm_s * params.cycle_s
    assert calls == [f"step:{50 + ramp:g}"]  # the PLC ramps the set point towards 80
    loop.close()


def test_control_semantics(params: BenchParams) -> None:
    calls: list[str] = []
    twin = TwinPlant(calls)
    server = HandBench(load_config(), params, twin)
    server.station.apply(Pause(cmd="pause"))
    server.cycle(0)
    assert twin.steps == 0  # paused: no plant step
    assert server.status()["state"] == "paused"
    with pytest.raises(ValueError, match="unknown defect 'worn_gears'"):
        server.station.apply(InjectFault(cmd="inject_fault", fault="worn_gears", element="K81"))
    with pytest.raises(ValueError, match="weak_clutch needs a shift element"):
        server.station.apply(InjectFault(cmd="inject_fault", fault="weak_clutch"))
    for name, value, match in [
        ("input_torque_nm", "a", "finite number"),
        ("pump_on", 1.0, "true or false"),
        ("gear", "11", "unknown gear"),
        ("pressure_bar.X99", 5.0, "unknown element"),
        ("pressure_bar.K81", -5.0, r"\[0, 16\] bar"),
        ("nope", 1.0, "unknown parameter"),
    ]:
        with pytest.raises(ValueError, match=match):
            server.station.apply(SetParam(cmd="set_param", name=name, value=value))
    server.station.apply(SetParam(cmd="set_param", name="gear", value="none"))
    assert server.station.tcu.command is not None
    assert set(server.station.tcu.command.pressure_bar) == {0.0}
    server.station.apply(SetParam(cmd="set_param", name="pressure_bar.K27", value=8.0))
    server.station.apply(Resume(cmd="resume"))
    server.cycle(1)
    k27 = params.train.element_names.index("K27")
    assert server.station.inputs.valve_command_ma[k27] == 500.0  # through the TCU calibration
    assert twin.inputs[-1].valve_command_ma[k27] == 500.0
    server.station.apply(Reset(cmd="reset", gear="5", output_speed_rad_s=200.0))
    assert calls[-1] == "reset:5"
    assert server.station.inputs.output_speed_set_rad_s == 200.0


def test_plant_failure_stops_with_exit_1_and_flushed_log(
    params: BenchParams, tmp_path: Path
) -> None:
    cfg = load_config()
    cfg = cfg.model_copy(
        update={
            "telemetry": replace_model(cfg.telemetry, enabled=False),
            "control": replace_model(cfg.control, enabled=False),
            "modbus": replace_model(cfg.modbus, port=0),
            "socketcand": replace_model(cfg.socketcand, port=0),
            "opcua": replace_model(cfg.opcua, endpoint="opc.tcp://127.0.0.1:0"),
        }
    )
    log = tmp_path / "t.bstl"
    result = run_server(cfg, params, str(log), 0.0, plant=TwinPlant([], fail_at=60))
    assert result.exit_code == 1
    assert result.error is not None
    assert "plant exploded" in result.error
    _, recs = read_log(log)
    assert recs.size == 60  # every executed cycle, the failing one included
    assert result.summary["cycles"] == 60
    assert "plant exploded" in json.loads(Path(f"{log}.summary.json").read_text())["error"]


def replace_model(model, **changes):
    return model.model_copy(update=changes)


def _spawn(tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable, "-m", "bench_server", "run",
            "--timing-log", str(tmp_path / "t.bstl"),
            "--telemetry", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*",
            "--modbus-port", "0", "--opcua-endpoint", "opc.tcp://127.0.0.1:0",
            "--socketcand-port", "0", *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )  # fmt: skip


def _endpoints(proc: subprocess.Popen[str]) -> dict[str, str]:
    found: dict[str, str] = {}
    assert proc.stderr is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(found) < 2:
        line = proc.stderr.readline()
        if not line:
            break
        for name in ("telemetry", "control"):
            if line.split()[1:2] == [name]:
                found[name] = line.split()[-1]
    return found


def test_real_run_for_2_s(tmp_path: Path, spawned) -> None:
    proc = spawned("--duration", "2")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "stopped after 2000 cycles" in out
    header, recs = read_log(tmp_path / "t.bstl")
    assert recs.size == 2000
    assert header.period_ns == 1_000_000
    assert recs["index"][-1] + 1 == 2000 + int(recs["skipped"].sum())
    assert "timer" in err
    assert "timerfd" in err


@pytest.fixture
def spawned(tmp_path: Path):
    procs: list[subprocess.Popen[str]] = []

    def start(*extra: str) -> subprocess.Popen[str]:
        procs.append(_spawn(tmp_path, *extra))
        return procs[-1]

    yield start
    for p in procs:  # never leave a server behind, even when a test fails
        if p.poll() is None:
            p.kill()
            p.wait(10)


def test_sigterm_flushes_the_log_and_exits_0_with_a_slow_subscriber(
    tmp_path: Path, spawned
) -> None:
    proc = spawned()
    ends = _endpoints(proc)
    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)  # subscribes and never reads
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVHWM, 1)
    sub.connect(ends["telemetry"])
    req = ctx.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.setsockopt(zmq.RCVTIMEO, 10_000)
    req.connect(ends["control"])
    req.send(b"not json")
    assert json.loads(req.recv())["ok"] is False
    req.send_json({"cmd": "set_param", "name": "input_torque_nm", "value": 60.0})
    rep = req.recv_json()
    assert rep["ok"] is True
    assert rep["result"]["plc"]["commands"]["input_torque_set_nm"] == 60.0  # PLC ramps it
    deadline = time.monotonic() + 30.0  # until 500 cycles ran past the full subscriber queue
    while True:
        req.send_json({"cmd": "status"})
        status = req.recv_json()["result"]
        if status["executed_cycles"] > 500 or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert status["executed_cycles"] > 500
    assert status["telemetry_sent"] > sub.getsockopt(zmq.RCVHWM)  # more than it takes in
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert out.count("\n") == 1
    assert out.startswith("bench-server: stopped after")
    _, recs = read_log(tmp_path / "t.bstl")
    cycles = int(out.split("stopped after ")[1].split()[0])
    assert recs.size == cycles >= status["executed_cycles"]
    req.close(0)
    sub.close(0)


def test_control_stop_command(tmp_path: Path, spawned) -> None:
    proc = spawned()
    ends = _endpoints(proc)
    req = zmq.Context.instance().socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.setsockopt(zmq.RCVTIMEO, 10_000)
    req.connect(ends["control"])
    # the endpoints are up before the first cycle: let it run a little before stopping it
    deadline = time.monotonic() + 30.0
    while True:
        req.send_json({"cmd": "status"})
        ran = req.recv_json()["result"]["executed_cycles"]
        if ran >= 100 or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert ran >= 100
    req.send_json({"cmd": "stop"})
    assert req.recv_json()["ok"] is True
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0
    _, recs = read_log(tmp_path / "t.bstl")
    assert recs.size == int(out.split("stopped after ")[1].split()[0]) >= ran
    req.close(0)


def test_inject_fault_adds_replaces_and_clears_defects(params: BenchParams) -> None:
    from bench_server.plant.kernel import FastBench
    from bench_server.plant.models.shift_element import E_MUS

    plant = FastBench(params)
    server = HandBench(load_config(), params, plant)
    k = params.train.element_names.index("K81")
    mu = params.elements[k].mu_static
    r = server.station.apply(InjectFault(cmd="inject_fault", fault="weak_clutch", element="K81"))
    assert r["uut"]["defects"] == [{"kind": "weak_clutch", "element": "K81", "factor": 0.7}]
    assert plant.coeffs.element[k, E_MUS] == pytest.approx(0.7 * mu)  # the kernel's mu_static
    r = server.station.apply(
        InjectFault(cmd="inject_fault", fault="weak_clutch", element="K81", value=0.5)
    )
    assert r["uut"]["defects"] == [{"kind": "weak_clutch", "element": "K81", "factor": 0.5}]
    assert plant.coeffs.element[k, E_MUS] == pytest.approx(0.5 * mu)  # replaced, not compounded
    server.station.apply(
        InjectFault(cmd="inject_fault", fault="speed_sensor_dropout", element="input")
    )
    server.cycle(0)
    server.cycle(1)
    assert (
        server.station.tcu.status(server.station._w_int, 1)["w_in_rpm"] == 0.0
    )  # the TCU's sensor is dead
    assert server.station.last is not None
    w_in = float(params.train.gears["3"].ratio) * server.station.last.w_out_rad_s  # 3rd gear holds
    assert server.station.last.w_in_rad_s == pytest.approx(
        w_in, rel=1e-3
    )  # the bench still sees it
    assert (
        server.station.plc.values(server.station.plc_in, server.station.last)["w_in_rad_s"]
        == server.station.last.w_in_rad_s
    )
    r = server.station.apply(InjectFault(cmd="inject_fault", fault="none"))
    assert r["uut"]["defects"] == []
    assert plant.coeffs.element[k, E_MUS] == pytest.approx(mu)
    for c in range(2, 80):  # the pulse wheel's edges again: 3 TCU samples of 20 ms
        server.cycle(c)
    assert server.station.tcu.status(server.station._w_int, 1)["w_in_rpm"] > 900.0


def test_defects_from_the_configuration_and_their_errors(
    params: BenchParams, tmp_path: Path
) -> None:
    from bench_server.plant.kernel import FastBench

    cfg = load_config(None)
    good = cfg.model_copy(
        update={
            "uut": cfg.uut.model_validate({"defects": [{"kind": "slow_fill", "element": "B05"}]})
        }
    )
    server = HandBench(good, params, FastBench(params))
    assert [(d.kind, d.element, d.factor) for d in server.station.defects] == [
        ("slow_fill", "B05", 2.0)
    ]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[uut.defects]]\nkind = "weak_clutch"\nelement = "K99"\n')
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "check-config", str(bad)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2
    assert "uut.defects.0" in p.stderr
    assert "weak_clutch needs a shift element" in p.stderr
    assert "Traceback" not in p.stderr


def test_an_unwritable_timing_log_is_refused_before_any_endpoint_opens(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--duration", "0.1",
         "--timing-log", str(tmp_path / "missing" / "t.bstl")],
        capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False,
    )  # fmt: skip
    assert p.returncode == 2
    assert p.stderr == (
        f"bench-server: option --timing-log: runtime.timing_log: cannot write "
        f"{tmp_path / 'missing' / 't.bstl'}: No such file or directory\n"
    )  # one line: no report, no ready line, no traceback
