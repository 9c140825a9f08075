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
