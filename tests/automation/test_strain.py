"""The tie-up time from bench signals (automation/strain.py), shared by sweep and automation."""

from __future__ import annotations

import pytest

from automation.strain import TieUp

R3 = 2.314815


def test_a_run_counts_from_its_first_sample_to_the_next_untied_one() -> None:
    t = TieUp(R3, 1.7)
    for k in range(10):  # the ratio held, C2 pressed: 10 samples 5 ms apart
        t.add(0.1 + 0.005 * k, R3 * 100.0, 100.0, 3.0)
    assert t.ms == pytest.approx(45.0)  # open: up to its last sample
    t.add(0.15, R3 * 90.0, 100.0, 3.0)  # C1 lets go: the ratio falls
    assert t.ms == pytest.approx(50.0)
    t.add(0.2, R3 * 100.0, 100.0, 3.0)  # a second run adds to the first
    t.add(0.202, R3 * 100.0, 100.0, 3.0)
    t.add(0.203, R3 * 90.0, 100.0, 3.0)
    assert t.ms == pytest.approx(53.0)


def test_a_lone_sample_and_an_unpressed_c2_add_nothing() -> None:
    t = TieUp(R3, 1.7)
    t.add(0.0, R3 * 100.0, 100.0, 1.0)  # ratio held, C2 still stroking: no tie-up
    t.add(0.005, R3 * 100.0, 100.0, 1.6)
    t.add(0.010, R3 * 130.0, 100.0, 2.0)  # flare: C1 already free
    t.add(0.015, R3 * 100.1, 100.0, 2.0)  # passing through R3 on the way down: one sample
    t.add(0.020, R3 * 95.0, 100.0, 2.0)
    t.add(0.025, 0.0, 0.0, 5.0)  # output standing: no ratio
    t.add(0.030, 0.0, 0.5, 5.0)
    assert t.ms == 0.0


def test_the_ratio_band_is_the_ratio_checks_and_signs_count() -> None:
    r = -4.931562  # reverse
    t = TieUp(r, 1.7)
    assert t.tied(r * 100.0 * 1.0019, 100.0, 2.0)
    assert not t.tied(r * 100.0 * 1.0021, 100.0, 2.0)
    assert not t.tied(-r * 100.0, 100.0, 2.0)
