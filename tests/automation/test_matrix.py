"""The matrix tool's parts that need no server: its table and its defect syntax."""

from __future__ import annotations

import pytest

from automation.matrix import GOOD, Row, failing, markdown, parse_defect


def test_the_table_marks_exactly_the_failing_procedures() -> None:
    rows = {
        GOOD: Row(set(), True, "", {}),
        ("worn_pump", "pump"): Row({"pump_check"}, False, "", {}),
    }
    assert markdown(rows, ("init", "pump_check")).splitlines() == [
        "| defect | init | pump_check |",
        "|---|---|---|",
        "| none (good unit) |  |  |",
        "| worn_pump pump |  | ✗ |",
    ]


def test_failing_reads_the_automations_json() -> None:
    res = {"procedures": [{"name": "init", "passed": True}, {"name": "park_lock", "passed": False}]}
    assert failing(res) == {"park_lock"}


def test_a_defect_is_kind_colon_element() -> None:
    assert parse_defect("dragging_clutch:K81") == ("dragging_clutch", "K81")
    for bad in ("dragging_clutch", ":K81", "dragging_clutch:"):
        with pytest.raises(ValueError, match="--defect takes kind:element"):
            parse_defect(bad)
