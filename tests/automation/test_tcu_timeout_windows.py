"""A measurement window in which the TCU reported a command timeout is no steady state.

In its safe state the TCU commands zero pressure: the elements open to their 0.2 bar base
pressure and the gear slips, so such a window measures neither the ratio nor the pressures
of the gear; the ratio check keeps sampling, and says so if the timeouts do not stop.
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import can

from automation import procedures
from automation.bench import PlcActuals, Tcu
from automation.plan import load_plan

PLAN = load_plan(Path(__file__).resolve().parents[2] / "automation" / "plans" / "guest.toml")
RATIO = PLAN.ratios["3"]


class FakeBench:
    """Gear 3 at 12 bar; the TCU reports a timeout in the first ``bad_windows`` windows."""

    def __init__(self, bad_windows: int) -> None:
        self.plan = PLAN.model_copy(
            update={"ratio_check": PLAN.ratio_check.model_copy(
                update={"settle_s": 0.0, "sample_s": 0.01, "steady_timeout_s": 0.3})}
        )  # fmt: skip
        self.tcu = SimpleNamespace(timeouts_reported=0, gear=lambda g, bar: None)
        self.bad_windows = bad_windows
        self.windows = 0

    def wait(self, seconds: float) -> None:
        pass

    def sample(self, seconds: float, every_s: float = 0.02):
        self.windows += 1
        timed_out = self.windows <= self.bad_windows
        p = dict.fromkeys(PLAN.elements, 0.2)
        if not timed_out:
            p |= dict.fromkeys(PLAN.gears["3"], 12.0)
        yield PlcActuals(100.0 * RATIO, 100.0, 50.0, 50.0 * RATIO, 0, 0, 3, p)
        if timed_out:
            self.tcu.timeouts_reported += 1
        time.sleep(0.005)


def test_windows_with_a_timeout_are_not_taken_as_steady() -> None:
    b = FakeBench(bad_windows=3)
    ratios, pressures = procedures.ratio_and_pressures(b)  # type: ignore[arg-type]
    assert b.windows >= 5  # two clean windows after the three with a timeout
    assert all(s.passed and not s.message for s in ratios + pressures)
    assert [s.value for s in pressures] == [12.0] * 3


def test_timeouts_to_the_end_are_named_in_the_steps() -> None:
    ratios, pressures = procedures.ratio_and_pressures(FakeBench(10**6))  # type: ignore[arg-type]
    assert [s.passed for s in pressures] == [False] * 3  # 0.2 bar: the open elements
    assert all(s.message == procedures.TIMED_OUT for s in ratios + pressures)


def test_the_tcu_counts_status_frames_that_report_a_timeout() -> None:
    channel = f"timeout-{uuid.uuid4().hex}"
    plan = PLAN.model_copy(
        update={"can": PLAN.can.model_copy(update={"interface": "virtual", "channel": channel})}
    )
    tcu = Tcu(plan)
    try:
        msg = tcu.db.get_message_by_name("TCU_Pressures_B")
        for flag in (0, 1, 1, 0):
            data = {s.name: 0 for s in msg.signals} | {"CmdTimeout": flag}
            frame = can.Message(arbitration_id=msg.frame_id, data=msg.encode(data, strict=False),
                                is_extended_id=False)  # fmt: skip
            tcu._on_frame(frame)
        assert tcu.timeouts_reported == 2
    finally:
        tcu.close()
