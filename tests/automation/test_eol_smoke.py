"""CI smoke: the reference automation against ``bench-server run``, only over the protocols.

The server runs as a subprocess (socketcand on loopback for CAN, Modbus/TCP for the PLC); the
automation runs as ``python -m automation`` in another. The good unit passes every procedure;
each UUT defect, injected live over the control socket, is caught by the procedure that should
catch it (and, where the physics shows it twice, by one more); all others pass. Then
SIGTERM, and the timing log must be flushed and readable.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from bench_server.benchmarks.common import control, free_port
from bench_server.runtime.timing_log import read_log

if TYPE_CHECKING:
    from collections.abc import Iterator

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "automation" / "plans" / "smoke.toml"
PROCEDURES = ("init", "ratio_check", "pressure_check", "plateau_check", "overlap_upshift",
              "load_reversal", "speed_sensors")  # fmt: skip

#: defect (kind, element) -> the procedures that fail on it (README: detection matrix). The
#: first is the one meant to catch it; a second one sees the same physics: a slow fill also
#: flattens the plateau (slope = rise / t_gap), and a leaking actuator's release plateau
#: never stands out above the falling command, so 0x0202 finds none.
MATRIX = {
    ("wrong_return_spring", "K81"): {"plateau_check"},
    ("weak_clutch", "K81"): {"load_reversal"},
    ("slow_fill", "K27"): {"overlap_upshift", "plateau_check"},
    ("leaking_actuator", "K38"): {"pressure_check", "plateau_check"},
    ("speed_sensor_dropout", "intermediate"): {"speed_sensors"},
}


class Server:
    def __init__(self, tmp: Path) -> None:
        self.can_port, self.modbus_port = free_port(), free_port()
        self.control = f"tcp://127.0.0.1:{free_port()}"
        self.log = tmp / "timing.bstl"
        self.tmp = tmp
        cfg = tmp / "bench.toml"
        cfg.write_text(
            "[telemetry]\nenabled = false\n"
            f'[control]\nendpoint = "{self.control}"\n'
            f"[socketcand]\nport = {self.can_port}\n"
            f"[modbus]\nport = {self.modbus_port}\n"
            "[opcua]\nenabled = false\n"
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
             "--timing-log", str(self.log)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stderr is not None
        deadline = time.monotonic() + 60
        seen = []
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            seen.append(line)
            if not line and self.proc.poll() is not None:
                pytest.fail(f"server exited: {''.join(seen)}")
            if line.split()[1:2] == ["modbus"]:
                return
        pytest.fail("server did not start")

    def request(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return control(self.control, cmd)

    def automation(self, name: str) -> tuple[int, dict[str, Any], str]:
        out, junit = self.tmp / f"{name}.json", self.tmp / f"{name}.xml"
        p = subprocess.run(
            [sys.executable, "-m", "automation", "run", str(PLAN),
             "--modbus-port", str(self.modbus_port), "--can-port", str(self.can_port),
             "--json", str(out), "--junit", str(junit)],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert out.exists(), p.stdout + p.stderr
        res = json.loads(out.read_text())
        failures = sum(int(s.get("failures", 0)) for s in ET.parse(junit).getroot())
        assert (failures == 0) == res["passed"]  # JUnit XML says the same as the JSON
        return p.returncode, res, p.stdout


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("eol"))
    yield s
    if s.proc.poll() is None:
        s.proc.kill()
        s.proc.wait()


def failing(res: dict[str, Any]) -> set[str]:
    return {p["name"] for p in res["procedures"] if not p["passed"]}


def test_the_good_unit_passes_every_procedure(server: Server) -> None:
    rc, res, out = server.automation("good")
    assert [p["name"] for p in res["procedures"]] == list(PROCEDURES)
    assert failing(res) == set(), out
    assert rc == 0
    ratios = next(p for p in res["procedures"] if p["name"] == "ratio_check")["steps"]
    assert len(ratios) == 10  # gears 1-9 and R, each measured


@pytest.mark.parametrize(("defect", "catchers"), list(MATRIX.items()), ids=lambda v: str(v))
def test_each_defect_is_caught_by_its_procedures_and_no_other(
    server: Server, defect: tuple[str, str], catchers: set[str]
) -> None:
    kind, element = defect
    rep = server.request({"cmd": "inject_fault", "fault": kind, "element": element})
    assert rep["ok"], rep
    try:
        rc, res, out = server.automation(kind)
    finally:
        assert server.request({"cmd": "inject_fault", "fault": "none"})["ok"]
    assert failing(res) == catchers, out
    assert rc == 1


def test_sigterm_stops_the_server_with_the_log_flushed(server: Server) -> None:
    server.proc.send_signal(signal.SIGTERM)
    assert server.proc.wait(30) == 0
    _, recs = read_log(server.log)
    assert recs.size > 10_000  # every cycle of the whole session is on disk
    assert (recs["index"][1:] > recs["index"][:-1]).all()
    summary = json.loads(Path(f"{server.log}.summary.json").read_text())
    assert summary["cycles"] == recs.size
    assert summary["error"] is None
