"""``bench-server audit`` on a real run, and on files that are not event logs.

The end-to-end test starts ``bench-server run`` as a user would, beats the heartbeat over
Modbus/TCP with pymodbus every 50 ms, stops the server by its control socket and audits the
event log with the real command in a subprocess.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

import pytest
from pymodbus.client import ModbusTcpClient

from bench_server.benchmarks.common import control, free_port
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

BEATS = 30  # ~1.5 s at 50 ms
PERIOD_S = 0.05


def audit(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bench_server", "audit", *argv],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )


@pytest.fixture
def server(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], int, str]]:
    """A running server with Modbus on a free port; never left behind."""
    modbus, ctl = free_port(), f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--timing-log", str(tmp_path / "t.bstl"),
         "--telemetry", "tcp://127.0.0.1:*", "--control", ctl, "--modbus-port", str(modbus),
         "--no-opcua", "--socketcand-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert proc.stderr is not None
    seen = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen.append(line)
        if not line:
            pytest.fail(f"server exited {proc.wait(10)}: {''.join(seen)}")
        if line.startswith("bench-server: ready:"):
            break
    try:
        yield proc, modbus, ctl
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _beat(port: int) -> int:
    """Write the heartbeat every 50 ms on an absolute grid; return the last value written."""
    with ModbusTcpClient("127.0.0.1", port=port) as c:
        t0 = time.monotonic()
        for i in range(1, BEATS + 1):
            time.sleep(max(0.0, t0 + i * PERIOD_S - time.monotonic()))
            assert not c.write_register(0, i, device_id=1).isError()
    return BEATS


def test_heartbeat_over_modbus_audited_and_nothing_lost_at_stop(
    tmp_path: Path, server: tuple[subprocess.Popen[str], int, str]
) -> None:
    proc, modbus, ctl = server
    # let the cycle run a little first: the first cycles after start-up are the slowest
    assert wait_for(lambda: control(ctl, {"cmd": "status"})["result"]["sim_time_s"] > 0.5)
    last = _beat(modbus)
    assert control(ctl, {"cmd": "stop"})["ok"] is True
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert out.startswith("bench-server: stopped after")
    events = tmp_path / "t.bstl.events.jsonl"
    text = events.read_text()
    assert text.endswith("\n")
    lines = [json.loads(line) for line in text.splitlines()]
    assert lines[0]["kind"] == "header"
    assert lines[0]["version"] == 1
    beats = [r for r in lines if r["kind"] == "write" and r["tag"] == "heartbeat"]
    assert [r["value"] for r in beats] == list(range(1, last + 1))  # the last one too
    assert {r["source"] for r in beats} == {"modbus"}
    proc2 = audit(str(tmp_path / "t.bstl"), "--json")
    assert proc2.returncode == 0, proc2.stderr
    rep: dict[str, Any] = json.loads(proc2.stdout)
    hb = rep["heartbeat"]
    assert hb["count"] == BEATS
    assert abs(hb["period_ms"]["p50"] - 50.0) <= 3.0, hb
    assert rep["commands"]["writes"] == BEATS
    assert rep["faults"] == []
    # the same file named directly, as key = value lines
    proc3 = audit(str(events))
    assert proc3.returncode == 0, proc3.stderr
    assert f"heartbeat.count = {BEATS}" in proc3.stdout.splitlines()


def _log(tmp_path: Path, rows: list[dict[str, Any]]) -> Path:
    path = tmp_path / "run.events.jsonl"
    head = {"kind": "header", "version": 1, "cycle_s": 0.001, "t0_unix_ns": None}
    path.write_text("".join(json.dumps(r) + "\n" for r in [head, *rows]))
    return path


def test_pairs_reactions_and_the_figure_from_the_command(tmp_path: Path) -> None:
    rows = [
        {"t_s": 0.0, "kind": "can_cmd", "signal": "pressure_bar.K81", "value": 10.0},
        {"t_s": 0.0, "kind": "can_cmd", "signal": "pressure_bar.B08", "value": 0.0},
        {"t_s": 1.0, "kind": "event", "name": "at_speed"},
        {"t_s": 1.2, "kind": "can_cmd", "signal": "pressure_bar.K81", "value": 0.0},
        {"t_s": 1.45, "kind": "can_cmd", "signal": "pressure_bar.B08", "value": 10.0},
    ]
    png = tmp_path / "fig" / "audit.png"
    proc = audit(
        str(_log(tmp_path, rows)), "--json", "--png", str(png),
        "--pair", "k81_b08=can_cmd:pressure_bar.K81:down,can_cmd:pressure_bar.B08:up",
        "--pair", "speed_to_release=event:at_speed,can_cmd:pressure_bar.K81:down",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["pairs"]["release_to_apply"]["interval_ms"]["p50"] == 250.0
    assert rep["pairs"]["k81_b08"] == {
        "interval_ms": {"p50": 250.0, "p99": 250.0, "min": 250.0, "max": 250.0},
        "count": 1,
    }
    assert rep["pairs"]["speed_to_release"]["interval_ms"]["max"] == 200.0
    assert rep["reactions"]["at_speed"]["ms"] == {"p50": 200.0, "p99": 200.0, "count": 1}
    assert rep["figures"] == [str(png)]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (None, "No such file or directory"),
        (b"BSTIMLOG\x01\x00\x00\x00\xff\xfe", "not text: invalid start byte"),
        (b"hello\n", "line 1 is not JSON"),
        (b'{"kind": "header", "version": 7}\n', "unsupported event log version 7"),
    ],
)
def test_a_bad_log_exits_2_naming_the_file(
    tmp_path: Path, content: bytes | None, reason: str
) -> None:
    path = tmp_path / "bad.events.jsonl"
    if content is not None:
        path.write_bytes(content)
    proc = audit(str(path))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.splitlines() == [f"bench-server: {path}: {reason}"]
    assert proc.stdout == ""


def test_a_timing_log_without_its_event_log_names_the_file_it_looked_for(tmp_path: Path) -> None:
    proc = audit(str(tmp_path / "t.bstl"))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"bench-server: {tmp_path / 't.bstl.events.jsonl'}: No such file or directory"
    )


def test_a_bad_pair_is_a_usage_error() -> None:
    proc = audit("x.jsonl", "--pair", "p=event:at_speed:up,write:heartbeat")
    assert proc.returncode == 2
    assert "up/down only for write and can_cmd" in proc.stderr


def test_a_scheduled_communication_fault_is_in_the_audit_with_its_start_and_end(
    tmp_path: Path,
) -> None:
    (tmp_path / "f.toml").write_text(
        'seed = 1\n[[fault]]\nname = "slow plc"\nendpoint = "modbus"\nkind = "delay"\n'
        'direction = "to_client"\ndelay_ms = 5.0\nstart_s = 0.2\nduration_s = 0.3\n'
    )
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--duration", "0.8", "--faults", "f.toml",
         "--timing-log", "t.bstl", "--telemetry", "tcp://127.0.0.1:*",
         "--control", "tcp://127.0.0.1:*", "--modbus-port", "0", "--no-opcua",
         "--socketcand-port", "0"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rep = audit(str(tmp_path / "t.bstl"), "--json")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["faults"] == [{"name": "slow plc", "start": 0.2, "end": 0.5}]
