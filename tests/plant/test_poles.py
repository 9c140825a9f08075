"""Pole analysis of paper eqs. 8 and 9 and the explicit-Euler checks."""

from __future__ import annotations

import pytest

from bench_server.plant.poles import euler_check, k_pi_min, kpki_poles


def test_k_pi_min_is_200_for_paper_setup() -> None:
    assert k_pi_min(0.1, 2e-3) == pytest.approx(200.0)


def test_paper_poles_and_euler_margins() -> None:
    p1, p2 = kpki_poles(0.1, 600.0, 2e-3)
    assert p1.imag == 0.0
    assert p2.imag == 0.0
    assert p1.real == pytest.approx(-550.5, abs=0.05)
    assert p2.real == pytest.approx(-5449.5, abs=0.05)
    chk = euler_check((p1, p2), 1e-4)
    assert chk.h_abs_p == pytest.approx((0.05505, 0.54495), abs=1e-5)
    assert chk.stable
    assert chk.no_sign_flip


def test_below_bound_poles_are_complex() -> None:
    p1, p2 = kpki_poles(0.1, 150.0, 2e-3)
    assert p1.imag != 0.0
    assert p1 == p2.conjugate()
    assert not euler_check((p1, p2), 1e-4).no_sign_flip


def test_at_bound_poles_coincide() -> None:
    p1, p2 = kpki_poles(0.1, 200.0, 2e-3)
    assert p1 == pytest.approx(p2)
    assert p1.real == pytest.approx(-1000.0)


def test_large_gain_flips_sign_then_goes_unstable() -> None:
    flip = euler_check(kpki_poles(0.1, 1500.0, 2e-3), 1e-4)
    assert flip.stable
    assert not flip.no_sign_flip
    unstable = euler_check(kpki_poles(0.1, 2500.0, 2e-3), 1e-4)
    assert not unstable.stable


@pytest.mark.parametrize(("m", "k", "ti"), [(0.0, 600.0, 2e-3), (0.1, -1.0, 2e-3), (0.1, 6.0, 0)])
def test_poles_reject_non_positive(m: float, k: float, ti: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        kpki_poles(m, k, ti)
