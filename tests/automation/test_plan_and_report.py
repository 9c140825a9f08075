"""The automation's own edges: bad plans, no bench, the JUnit/JSON verdicts."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from automation.plan import PlanError, load_plan
from automation.report import Procedure, Step, as_dict, write_junit

PLAN = Path(__file__).resolve().parents[2] / "automation" / "plans" / "smoke.toml"


def test_the_shipped_plan_loads_with_the_dbc_resolved() -> None:
    plan = load_plan(PLAN)
    assert Path(plan.dbc_file).is_file()
    assert set(plan.ratios) == set(plan.gears) == set(plan.ratio_check.gears)


def test_a_bad_plan_names_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        PLAN.read_text().replace("tolerance = 0.002             # +-0.2 %", 'tolerance = "x"')
    )
    with pytest.raises(PlanError, match=r"bad.toml: ratio_check.tolerance: "):
        load_plan(bad)
    bad.write_text(PLAN.read_text().replace('"init", "oil_check"', '"init", "paint_check"'))
    with pytest.raises(PlanError, match="unknown \\['paint_check'\\]"):
        load_plan(bad)


def test_no_bench_is_exit_2_with_the_reason() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "automation", "run", str(PLAN), "--modbus-port", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2
    assert "no Modbus/TCP server at 127.0.0.1:1" in p.stderr
    assert "Traceback" not in p.stderr


def test_verdicts_in_json_and_junit(tmp_path: Path) -> None:
    ok = Procedure("ratio_check", [Step("gear 3 ratio", 2.3148, 2.31, 2.32)])
    bad = Procedure("pressure_check", [Step("gear 1 K38 pressure", 9.0, 11.5, 12.5, "bar")])
    broken = Procedure("plateau_check", error="BenchError: no answer")
    nan = Step("x", float("nan"), None, None)
    assert not nan.passed  # a value that is not a number never passes
    res = as_dict([ok, bad, broken])
    assert res["passed"] is False
    assert [p["passed"] for p in res["procedures"]] == [True, False, False]  # type: ignore[index]
    json.dumps(res)
    path = tmp_path / "r.xml"
    write_junit([ok, bad, broken], path)
    suites = {s.get("name"): s for s in ET.parse(path).getroot()}
    assert suites["ratio_check"].get("failures") == "0"
    assert suites["pressure_check"].get("failures") == "1"
    fail = suites["pressure_check"].find("testcase/failure")
    assert fail is not None
    assert "9.0 bar not in [11.5, 12.5]" in (fail.get("message") or "")
    assert suites["plateau_check"].find("testcase/error") is not None


def test_the_timed_plan_takes_the_routines_limits_where_it_gives_none() -> None:
    plan = load_plan(PLAN.parent / "timed.toml")
    assert plan.procedures == ("init", "oil_check", "overlap_upshift_timed", "overlap_upshift")
    t = plan.overlap_upshift_timed
    assert (t.from_gear, t.to_gear, t.tau_ms, t.hold_bar, t.shift_bar) == ("3", "4", 250, 12.0, 6.0)
    assert (t.sync_time_ms, t.max_torque_dip_nm, t.max_tie_up_ms) == (None, None, None)
    assert plan.overlap_upshift.sync_time_ms == (100.0, 700.0)  # what the procedure then uses


def test_comms_counts_in_json_and_junit(tmp_path: Path) -> None:
    counts = {"modbus_reconnects": 2, "modbus_retries": 3, "uds_timeouts": 1, "uds_retries": 0}
    a = Procedure("init", [Step("mode running", 3.0, 3.0, 3.0)], comms=counts)
    b = Procedure("oil_check", [Step("oil", 80.0, 77.0, 83.0)], comms=dict.fromkeys(counts, 1))
    res = as_dict([a, b])
    assert res["passed"] is True  # a retry is no verdict
    assert res["comms"] == {"modbus_reconnects": 3, "modbus_retries": 4, "uds_timeouts": 2,
                            "uds_retries": 1}  # fmt: skip
    path = tmp_path / "r.xml"
    write_junit([a, b], path)
    init = next(s for s in ET.parse(path).getroot() if s.get("name") == "init")
    props = {p.get("name"): p.get("value") for p in init.iterfind("properties/property")}
    assert props == {k: str(v) for k, v in counts.items()}
