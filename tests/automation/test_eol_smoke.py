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
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from automation.matrix import GOOD, Row, Server, measure
from bench_server.runtime.timing_log import read_log

if TYPE_CHECKING:
    from collections.abc import Iterator

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "automation" / "plans" / "smoke.toml"
PROCEDURES = ("init", "oil_check", "ratio_check", "pressure_check", "plateau_check",
              "overlap_upshift", "load_reversal", "speed_sensors", "drag_test", "pump_check",
              "park_lock")  # fmt: skip

#: defect (kind, element) -> the procedures that fail on it (docs/automation.md: detection
#: matrix). The first is the one meant to catch it; a second one sees the same physics: a
#: slow fill also flattens the plateau (slope = rise / t_gap), and a leaking actuator's
#: release plateau never stands out above the falling command, so 0x0202 finds none.
MATRIX = {
    ("wrong_return_spring", "K81"): {"plateau_check"},
    ("weak_clutch", "K81"): {"load_reversal"},
    ("slow_fill", "K27"): {"overlap_upshift", "plateau_check"},
    ("leaking_actuator", "K38"): {"pressure_check", "plateau_check"},
    ("speed_sensor_dropout", "intermediate"): {"speed_sensors"},
    ("sensor_missing_tooth", "intermediate"): {"speed_sensors"},
    ("sensor_wrong_teeth", "intermediate"): {"speed_sensors"},
    ("dragging_clutch", "K81"): {"drag_test"},
    ("worn_pump", "pump"): {"pump_check"},
    ("weak_park_spring", "park"): {"park_lock"},
}


#: the matrix's 11 runs of the whole plan (~80 s each) take ~7.5 min on two servers at once:
#: more than the suite's 300 s per test, which counts the module fixture's set-up. (Three
#: servers on the two cores took 5 min, but once starved a run into a PLC fault.)
pytestmark = pytest.mark.timeout(1200)


@pytest.fixture(scope="module")
def matrix() -> dict[tuple[str, str], Row]:
    """The plan on the good unit and on every defect, two servers at once (measured)."""
    return measure(PLAN, list(MATRIX), workers=2)


def test_the_good_unit_passes_every_procedure(matrix: dict[tuple[str, str], Row]) -> None:
    good = matrix[GOOD]
    assert good.failing == set(), good.text
    assert good.passed


@pytest.mark.parametrize(("defect", "catchers"), list(MATRIX.items()), ids=lambda v: str(v))
def test_each_defect_is_caught_by_its_procedures_and_no_other(
    matrix: dict[tuple[str, str], Row], defect: tuple[str, str], catchers: set[str]
) -> None:
    row = matrix[defect]
    assert row.failing == catchers, row.text
    assert not row.passed


def test_every_procedure_reports_in_the_plans_order(matrix: dict[tuple[str, str], Row]) -> None:
    # (the tool checks that JUnit XML, JSON and the exit code agree, on every run)
    res = matrix[GOOD].result
    assert [p["name"] for p in res["procedures"]] == list(PROCEDURES)
    ratios = next(p for p in res["procedures"] if p["name"] == "ratio_check")["steps"]
    assert len(ratios) == 10  # gears 1-9 and R, each measured


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("eol"))
    yield s
    s.stop()


def test_sigterm_stops_the_server_with_the_log_flushed(server: Server) -> None:
    time.sleep(11.0)  # more than 10 000 cycles of a server nobody drives
    server.proc.send_signal(signal.SIGTERM)
    assert server.proc.wait(30) == 0
    _, recs = read_log(server.log)
    assert recs.size > 10_000  # every cycle of the whole session is on disk
    assert (recs["index"][1:] > recs["index"][:-1]).all()
    summary = json.loads(Path(f"{server.log}.summary.json").read_text())
    assert summary["cycles"] == recs.size
    assert summary["error"] is None
