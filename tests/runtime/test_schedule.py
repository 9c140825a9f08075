"""Deadline grid, catch-up and skip policy under exact integer times."""

from __future__ import annotations

import pytest

from bench_server.runtime.schedule import Schedule

T = 1_000_000


def test_deadlines_are_absolute_with_phase() -> None:
    s = Schedule(T, t0_ns=10_000, phase_ns=T // 2)
    assert [s.deadline(k) for k in range(3)] == [510_000, 1_510_000, 2_510_000]


def test_on_time_cycles_advance_by_one() -> None:
    s = Schedule(T, 0)
    for k in range(5):
        assert s.index == k
        assert s.finish(s.deadline(k) + 200_000) == (False, 0)
    assert s.overruns_total == 0


def test_late_start_does_not_drift_the_grid() -> None:
    s = Schedule(T, 0)
    s.finish(s.deadline(0) + 900_000)  # long but in time
    assert s.index == 1
    assert s.deadline(1) == T  # not 1.9 ms: no drift


def test_overrun_within_catch_up_runs_late_cycles() -> None:
    s = Schedule(T, 0, max_catch_up=3)
    overrun, skipped = s.finish(s.deadline(0) + int(2.5 * T))  # deadlines 1 and 2 passed
    assert overrun
    assert skipped == 0
    assert s.index == 1  # cycle 1 runs now, late
    assert s.overruns_total == 1


def test_overrun_beyond_catch_up_skips_and_counts() -> None:
    s = Schedule(T, 0, max_catch_up=3)
    overrun, skipped = s.finish(s.deadline(0) + int(5.5 * T))  # deadlines 1..5 passed
    assert overrun
    assert skipped == 5
    assert s.index == 6
    assert s.deadline(6) > 5.5 * T  # the next cycle is in the future
    assert s.skipped_total == 5


def test_zero_catch_up_skips_every_late_cycle() -> None:
    s = Schedule(T, 0, max_catch_up=0)
    assert s.finish(s.deadline(1) + 1) == (True, 1)
    assert s.index == 2


def test_finishing_exactly_at_the_next_deadline_is_not_an_overrun() -> None:
    s = Schedule(T, 0, max_catch_up=0)
    assert s.finish(s.deadline(1)) == (False, 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"period_ns": 0}, "period"), ({"phase_ns": T}, "phase"), ({"max_catch_up": -1}, "catch")],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    args = {"period_ns": T, "t0_ns": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        Schedule(**args)
