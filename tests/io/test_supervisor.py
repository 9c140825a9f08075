"""The supervisor: endpoints open in order and close in reverse, whatever fails; the registry."""

from __future__ import annotations

import asyncio
import importlib
from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.core.errors import ConfigError
from bench_server.io import endpoint
from bench_server.io.endpoint import Endpoint
from bench_server.io.supervisor import Supervisor

if TYPE_CHECKING:
    from pathlib import Path


class Probe(Endpoint):
    """An endpoint that logs its hooks (unit test only)."""

    def __init__(self, name: str, log: list[str], fail_open: bool = False, hang: bool = False):
        self.name = name
        self.log = log
        self.fail_open = fail_open
        self.hang = hang
        self.status_path = ("x", name)

    async def open(self) -> None:
        self.log.append(f"open {self.name}")
        if self.fail_open:
            raise ConfigError("configuration", f"{self.name}.port", "cannot listen")

    def drain(self, station: object) -> None:
        self.log.append(f"drain {self.name}")

    def emit(self, station: object, k: int) -> None:
        self.log.append(f"emit {self.name} {k}")

    def status(self) -> dict[str, int]:
        return {"n": len(self.log)}

    async def close(self) -> None:
        self.log.append(f"close {self.name}")
        if self.hang:
            await asyncio.sleep(3600)


def test_open_in_order_step_in_order_close_in_reverse() -> None:
    log: list[str] = []

    async def scenario() -> dict:
        async with Supervisor() as sup:
            for n in ("a", "b", "c"):
                await sup.start(Probe(n, log))
            sup.drain(None)  # type: ignore[arg-type]
            sup.emit(None, 7)  # type: ignore[arg-type]
            status: dict = {"x": None}
            sup.status_into(status)
            assert sup.describe() == {"a": "a", "b": "b", "c": "c"}
            assert sup.get("b") is sup.endpoints[1]
            assert sup.get("d") is None
        return status

    status = asyncio.run(scenario())
    assert log == [
        "open a", "open b", "open c", "drain a", "drain b", "drain c",
        "emit a 7", "emit b 7", "emit c 7", "close c", "close b", "close a",
    ]  # fmt: skip
    assert status == {"x": {"a": {"n": 9}, "b": {"n": 9}, "c": {"n": 9}}}


def test_a_failing_open_closes_it_and_every_opened_one_and_raises() -> None:
    log: list[str] = []

    async def scenario() -> None:
        async with Supervisor() as sup:
            await sup.start(Probe("a", log))
            await sup.start(Probe("b", log, fail_open=True))
            await sup.start(Probe("c", log))  # never reached

    with pytest.raises(ConfigError, match=r"b\.port: cannot listen"):
        asyncio.run(scenario())
    assert log == ["open a", "open b", "close b", "close a"]


def test_a_failing_cycle_still_closes_everything() -> None:
    log: list[str] = []

    async def scenario() -> None:
        async with Supervisor() as sup:
            await sup.start(Probe("a", log))
            await sup.start(Probe("b", log))
            raise RuntimeError("plant exploded")

    with pytest.raises(RuntimeError, match="plant exploded"):
        asyncio.run(scenario())
    assert log[-2:] == ["close b", "close a"]


def test_an_endpoint_that_does_not_close_is_given_up_after_the_grace_time(
    capsys: pytest.CaptureFixture[str],
) -> None:
    log: list[str] = []

    async def scenario() -> float:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        async with Supervisor(grace_s=0.2) as sup:
            await sup.start(Probe("a", log))
            await sup.start(Probe("stuck", log, hang=True))
        return loop.time() - t0

    took = asyncio.run(scenario())
    assert log[-2:] == ["close stuck", "close a"]  # the others still close
    assert took >= 0.2  # it was waited for, then given up (no upper bound: noisy machines)
    assert "stuck did not close within 0.2 s" in capsys.readouterr().err


def test_every_registered_kind_is_one_module_with_a_make_factory() -> None:
    assert list(endpoint.KINDS) == [
        "faults", "can", "socketcand", "doip", "control", "modbus", "opcua", "s7", "hmi",
        "telemetry", "record", "events",
    ]  # fmt: skip
    for kind, module in endpoint.KINDS.items():
        mod = importlib.import_module(module)
        assert callable(mod.make), kind


def test_the_configuration_switches_kinds_on_in_registry_order() -> None:
    assert endpoint.enabled(load_config()) == [
        "faults", "can", "socketcand", "doip", "control", "modbus", "opcua", "s7", "hmi",
        "telemetry",
    ]  # fmt: skip
    # the event log goes beside the run's timing log
    assert endpoint.enabled(load_config(), "t.bstl")[-1] == "events"
    off = {
        k: (False, "t")
        for k in (
            "can.enabled",
            "modbus.enabled",
            "opcua.enabled",
            "s7.enabled",
            "doip.enabled",
            "hmi.enabled",
        )
    }
    cfg = load_config(None, {**off, "record.dir": ("out", "t")})
    assert endpoint.enabled(cfg) == ["faults", "control", "telemetry", "record", "events"]


def test_a_real_endpoint_that_cannot_listen_releases_the_ones_opened_before_it(
    tmp_path: Path,
) -> None:
    """Modbus finds its port taken: exit as a config error, and CAN, control are closed again."""
    import socket

    import zmq

    from bench_server.app import run_server
    from bench_server.config.plant import load_bench_params

    with socket.socket() as taken, socket.socket() as probe:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        probe.bind(("127.0.0.1", 0))
        control_port = probe.getsockname()[1]
        probe.close()
        cfg = load_config(
            None,
            {
                "control.endpoint": (f"tcp://127.0.0.1:{control_port}", "t"),
                "modbus.port": (taken.getsockname()[1], "t"),
                "socketcand.port": (0, "t"),
                "opcua.enabled": (False, "t"),
                "telemetry.enabled": (False, "t"),
            },
        )
        with pytest.raises(ConfigError) as info:
            run_server(cfg, load_bench_params(cfg), str(tmp_path / "t.bstl"), 1.0)
    assert info.value.field == "modbus.port"
    # the control socket opened before it is free again: it can be bound at once
    rep = zmq.Context.instance().socket(zmq.REP)
    try:
        rep.bind(f"tcp://127.0.0.1:{control_port}")
    finally:
        rep.close(0)


def _run_on_taken_port(tmp_path: Path, *args: str) -> str:
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--duration", "0.5",
         "--timing-log", str(tmp_path / "t.bstl"), *args],
        capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_a_taken_port_names_the_endpoint_the_address_the_cause_and_the_source(
    tmp_path: Path,
) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cause = "address already in use"
        # from the command line
        line = _run_on_taken_port(tmp_path, "--modbus-port", str(port), "--no-opcua")
        assert line == (
            f"bench-server: option --modbus-port: modbus.port: Modbus/TCP cannot listen on "
            f"127.0.0.1:{port}: {cause}"
        )
        # from a configuration file
        cfg = tmp_path / "bench.toml"
        cfg.write_text(f"[socketcand]\nport = {port}\n")
        line = _run_on_taken_port(tmp_path, "--config", str(cfg), "--no-opcua")
        assert line == (
            f"bench-server: {cfg}: socketcand.port: socketcand cannot listen on "
            f"127.0.0.1:{port}: {cause}"
        )
        line = _run_on_taken_port(
            tmp_path, "--control", f"tcp://127.0.0.1:{port}", "--no-opcua", "--no-modbus"
        )
        assert line == (
            f"bench-server: option --control: control.endpoint: control cannot listen on "
            f"tcp://127.0.0.1:{port}: {cause}"
        )
        line = _run_on_taken_port(tmp_path, "--opcua-endpoint", f"opc.tcp://127.0.0.1:{port}")
        assert line == (
            f"bench-server: option --opcua-endpoint: opcua.endpoint: OPC UA cannot listen on "
            f"opc.tcp://127.0.0.1:{port}: {cause}"
        )
