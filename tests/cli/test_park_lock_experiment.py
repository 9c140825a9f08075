"""``bench-server experiment park-lock --json``: ratchet speed, hold and release figures."""

from __future__ import annotations

import contextlib
import io
import json
from typing import TYPE_CHECKING

import pytest

from bench_server.cli import main

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("park")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["experiment", "park-lock", "--json", "--out", str(out)]) == 0
    return json.loads(buf.getvalue()), out


def test_the_sweep_finds_theta_gap_over_t_drop(result: tuple[dict, Path]) -> None:
    r, _ = result
    assert r["engaged_below_ratchet_speed"] is True
    assert r["theory_ratchet_speed_rad_s"] == pytest.approx(10.0)
    assert r["ratchet_speed_rad_s"] == pytest.approx(10.0, rel=0.01)
    assert r["resolution_rad_s"] < 0.01
    assert r["ratchet_events"] > 0
    assert all(0.9 <= n <= 1.01 for n in r["ratchets_per_pitch"])  # one per pitch
    below = [p for p in r["sweep"] if p["speed_rad_s"] < r["ratchet_speed_rad_s"]]
    assert below
    assert all(p["engaged"] for p in below)
    assert not any(p["engaged"] for p in r["sweep"] if p["speed_rad_s"] > 10.0)


def test_holds_880_nm_without_slip(result: tuple[dict, Path]) -> None:
    r, _ = result
    h = r["hold"]
    assert r["hold_torque_nm"] >= 880.0
    assert h["engaged_throughout"]
    assert h["twist_bounded"]
    assert h["within_pitch_plus_backlash"]


def test_release_under_load_follows_the_force_rule(result: tuple[dict, Path]) -> None:
    r, out = result
    limit = r["setup"]["release_limit_nm"]
    ok, over = (
        r["release_under_load"]["at_hold_torque"],
        r["release_under_load"]["above_release_limit"],
    )
    assert ok["held_nm"] < limit
    assert ok["released_at_load"]
    assert ok["released"]
    assert over["held_nm"] > limit
    assert not over["released_at_load"]
    assert over["released"]
    assert over["released_at_nm"] == pytest.approx(limit, rel=0.01)
    assert over["delay_s"] > 0.1
    assert (out / "park_lock.png").stat().st_size > 10_000
    assert r["figures"] == [str(out / "park_lock.png")]
