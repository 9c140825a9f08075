"""The cycle runner under a manual clock: latency, execution time, jitter, policy, failures."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.runtime.clock import ManualClock
from bench_server.runtime.cycle import CycleRunner
from bench_server.runtime.schedule import Schedule
from bench_server.runtime.timing_log import TimingLog, read_log

if TYPE_CHECKING:
    from pathlib import Path

T = 1_000_000


def make(tmp_path: Path, work_ns: list[int], clock: ManualClock, catch_up: int = 3, spin: int = 0):
    sched = Schedule(T, t0_ns=0, phase_ns=T // 2, max_catch_up=catch_up)
    log = TimingLog(tmp_path / "t.bstl", T, 0, 0, buffer_records=4)
    order: list[int] = []

    def work(k: int) -> None:
        order.append(k)
        clock.advance(work_ns[len(order) - 1])

    return CycleRunner(sched, work, clock, log, spin_margin_ns=spin), log, order


def wake_at(clock: ManualClock, t_ns: int) -> None:
    clock.t_ns = max(clock.t_ns, t_ns)


def test_records_latency_exec_and_jitter(tmp_path: Path) -> None:
    clock = ManualClock()
    runner, log, order = make(tmp_path, [200_000, 300_000, 100_000], clock)
    wakes = [T // 2 + 40_000, 3 * T // 2 + 10_000, 5 * T // 2 + 70_000]
    nxt = runner.first_wake_ns()
    assert nxt == T // 2
    for w in wakes:
        wake_at(clock, w)
        nxt = runner.tick()
    assert nxt == 7 * T // 2
    log.close()
    _, recs = read_log(tmp_path / "t.bstl")
    assert recs["index"].tolist() == [0, 1, 2]
    assert recs["deadline_ns"].tolist() == [T // 2, 3 * T // 2, 5 * T // 2]
    assert recs["latency_ns"].tolist() == [40_000, 10_000, 70_000]
    assert recs["exec_ns"].tolist() == [200_000, 300_000, 100_000]
    assert recs["jitter_ns"].tolist() == [0, -30_000, 60_000]
    assert recs["overrun"].tolist() == [0, 0, 0]
    assert order == [0, 1, 2]


def test_overrun_catches_up_then_skips(tmp_path: Path) -> None:
    clock = ManualClock()
    runner, log, _ = make(tmp_path, [2_500_000, 10_000, 10_000, 6_000_000, 10_000], clock)
    wake_at(clock, runner.first_wake_ns())
    nxt = runner.tick()  # cycle 0 runs 2.5 ms: deadlines 1 and 2 passed -> catch up
    assert runner.schedule.index == 1
    assert nxt < clock.now_ns()  # due already: the timer fires at once
    runner.tick()  # cycle 1, late
    runner.tick()  # cycle 2, late
    assert runner.schedule.index == 3
    wake_at(clock, runner.schedule.deadline(3))
    runner.tick()  # cycle 3 runs 6 ms: more than 3 deadlines passed -> skip
    assert runner.schedule.skipped_total == 5
    assert runner.schedule.index == 9
    wake_at(clock, runner.schedule.deadline(9))
    runner.tick()
    log.close()
    _, recs = read_log(tmp_path / "t.bstl")
    assert recs["index"].tolist() == [0, 1, 2, 3, 9]
    # cycle 1 ran late and ended after deadline 2 as well: an overrun too
    assert recs["overrun"].tolist() == [1, 1, 0, 1, 0]
    assert recs["skipped"].tolist() == [0, 0, 0, 5, 0]
    assert recs["latency_ns"][1] > 0  # the late cycle shows its lateness


def test_failing_work_is_logged_then_raised(tmp_path: Path) -> None:
    clock = ManualClock()
    sched = Schedule(T, 0)
    log = TimingLog(tmp_path / "t.bstl", T, 0, 0)

    def work(k: int) -> None:
        if k == 2:
            raise RuntimeError("plant blew up")

    runner = CycleRunner(sched, work, clock, log)
    runner.tick()
    clock.advance(T)
    runner.tick()
    clock.advance(T)
    with pytest.raises(RuntimeError, match="blew up"):
        runner.tick()
    log.close()
    assert read_log(tmp_path / "t.bstl")[1]["index"].tolist() == [0, 1, 2]


def test_stop_and_max_cycles(tmp_path: Path) -> None:
    clock = ManualClock()
    runner = CycleRunner(
        Schedule(T, 0), lambda k: None, clock, TimingLog(None, T, 0, 0), max_cycles=2
    )
    assert not runner.finished
    runner.tick()
    clock.advance(T)
    runner.tick()
    assert runner.finished
    other = CycleRunner(Schedule(T, 0), lambda k: None, clock, TimingLog(None, T, 0, 0))
    other.stop()
    assert other.finished


def test_spin_margin_wakes_early_and_spins_to_the_deadline(tmp_path: Path) -> None:
    class SteppingClock(ManualClock):
        def now_ns(self) -> int:  # every read moves time on: a spinning loop terminates
            self.t_ns += 7_000
            return self.t_ns

    clock = SteppingClock()
    sched = Schedule(T, 0)
    log = TimingLog(None, T, 0, 0)
    runner = CycleRunner(sched, lambda k: None, clock, log, spin_margin_ns=100_000)
    assert runner.first_wake_ns() == -100_000
    clock.t_ns = -100_000
    nxt = runner.tick()
    assert nxt == T - 100_000
    rec = runner.last
    assert rec is not None
    assert 0 <= rec.latency_ns < 14_000  # woke in the margin, spun to the deadline
