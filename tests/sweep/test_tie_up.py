"""The tau study of paper section 3 through the sweep's verdict: clean up to 250 ms, failing
from 300 ms on the off-going element's tie-up (its strain), not on any other limit."""

from __future__ import annotations

from typing import Any

import pytest

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.sweep.batch import Shift, run_chunk
from bench_server.sweep.shift_params import PARAMS

TAUS = (150.0, 250.0, 300.0, 400.0)


@pytest.fixture(scope="module")
def rows() -> dict[float, dict[str, Any]]:
    cfg = load_config(None)
    got = run_chunk(
        cfg, load_bench_params(cfg, None), Shift(),
        [(i, {"tau_ms": t, "duration_s": 2.0}) for i, t in enumerate(TAUS)],
    )  # fmt: skip
    return {r["tau_ms"]: r for r in got}


def test_the_verdict_flips_between_250_and_300_ms_on_the_tie_up(
    rows: dict[float, dict[str, Any]],
) -> None:
    limit = PARAMS["max_tie_up_ms"][0]
    for tau in (150.0, 250.0):
        r = rows[tau]
        assert (r["verdict"], r["failed"], r["error"]) == ("pass", "", ""), r
        assert r["tie_up_ms"] == 0.0  # C1 lets go before C2 presses: no tie-up at all
    for tau in (300.0, 400.0):
        r = rows[tau]
        assert (r["verdict"], r["failed"], r["error"]) == ("fail", "tie_up", ""), r
        assert r["pass_tie_up"] is False
    # with margin on both sides of the limit, not a razor edge (<= 2 ms at 250 on the grid)
    assert rows[300.0]["tie_up_ms"] >= limit + 3.0
    assert rows[400.0]["tie_up_ms"] > 50.0


def test_the_tie_up_is_where_c1_does_its_friction_work(
    rows: dict[float, dict[str, Any]],
) -> None:
    e1 = {t: r["energy_c1_j"] for t, r in rows.items()}
    # C1 torn loose under load only when tied up; before, only its drag once released
    assert e1[250.0] < 10.0 < 50.0 < e1[400.0]
