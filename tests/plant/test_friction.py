"""Friction models: true sticking, sliding at the slip level, dissipation, tanh creep."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench_server.plant.friction import (
    EventFriction,
    FrictionMode,
    KpkiFriction,
    TanhFriction,
    clutch_capacity_nm,
)
from bench_server.plant.lookup import LookupTable
from bench_server.plant.params import FrictionCharacteristic, KpkiParams

H = 1e-4
M = 0.1
F_STICK, F_SLIP = 0.25, 0.2
CHAR = FrictionCharacteristic(F_STICK, LookupTable.constant(F_SLIP))


def push(model: KpkiFriction | TanhFriction, force: float, seconds: float, mass: float = M):
    """Constant force on a mass resting on the contact; return (v history, x)."""
    v = x = 0.0
    vs = []
    for _ in range(round(seconds / H)):
        f = model.step(v, 1.0, H)
        x += H * v
        v += H * (force - f) / mass
        vs.append(v)
    return vs, x


@settings(max_examples=60, deadline=None)
@given(fraction=st.floats(-0.98, 0.98))
def test_kpki_stays_stuck_below_f_stick(fraction: float) -> None:
    kp = KpkiFriction(KpkiParams(), CHAR)
    modes = set()
    v = 0.0
    tail = []
    n = round(0.3 / H)
    for i in range(n):
        f = kp.step(v, 1.0, H)
        modes.add(kp.mode)
        v += H * (fraction * F_STICK - f) / M
        if i > n - round(0.1 / H):
            tail.append(abs(v))
    assert modes == {FrictionMode.STICK}
    assert max(tail) <= 1e-6
    assert kp.force == pytest.approx(fraction * F_STICK, abs=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_kpki_slides_with_slip_level_above_f_stick(sign: float) -> None:
    force = sign * 1.2 * F_STICK
    kp = KpkiFriction(KpkiParams(), CHAR)
    vs, _ = push(kp, force, 0.2)
    assert kp.mode is FrictionMode.SLIP
    assert kp.force == pytest.approx(sign * F_SLIP, rel=1e-12)
    accel = (vs[-1] - vs[-101]) / (100 * H)
    assert accel == pytest.approx((force - sign * F_SLIP) / M, rel=1e-6)


def mass_spring(model, mass: float, spring: float, vd: float, seconds: float, h: float):
    """Mass-spring benchmark; return per-step (v, f, f_spring) lists."""
    x = v = xd = 0.0
    out = []
    for _ in range(round(seconds / h)):
        fc = spring * (xd - x)
        f = model.step(v, 1.0, fc, h) if isinstance(model, EventFriction) else model.step(v, 1.0, h)
        out.append((v, f, fc))
        x += h * v
        v += h * (fc - f) / mass
        xd += h * vd
    return out


@settings(max_examples=12, deadline=None)
@given(
    mass=st.floats(0.05, 0.4),
    spring=st.floats(80.0, 400.0),
    vd=st.floats(1.5e-3, 5e-3),
)
def test_kpki_never_feeds_energy_over_a_stick_slip_cycle(
    mass: float, spring: float, vd: float
) -> None:
    # gains scaled with the mass as in the paper: K_PI = 0.6 m / h, inside the pole window
    # and v0+ above the ~F/K_PI speed a sudden load step can cause
    k_pi = 0.6 * mass / H
    params = KpkiParams(k_pi=k_pi, v0_plus=2 * F_STICK / k_pi, v0_minus=F_STICK / k_pi / 25)
    kp = KpkiFriction(params, CHAR)
    first_breakaway_s = F_STICK / (spring * vd)
    trace = mass_spring(kp, mass, spring, vd, 3 * first_breakaway_s + 0.5, H)
    # break-aways: the mass starts moving after rest
    starts = [i for i in range(1, len(trace)) if abs(trace[i][0]) >= vd / 2 > abs(trace[i - 1][0])]
    assert len(starts) >= 2, "expected at least one full stick-slip cycle"
    for a, b in itertools.pairwise(starts):
        work = sum(f * v * H for v, f, _ in trace[a:b])
        assert work > 0.0


def test_tanh_creeps_under_sub_breakaway_force() -> None:
    th = TanhFriction(2.5e-4, CHAR)
    vs, x = push(th, 0.15, 1.0)
    kp = KpkiFriction(KpkiParams(), CHAR)
    vk, xk = push(kp, 0.15, 1.0)
    assert vs[-1] > 1e-5  # keeps creeping at v ~ v0 atanh(F / mu F_N)
    assert x > 0.5 * vs[-1]
    assert abs(vk[-1]) < 1e-9  # kpki: true sticking under the same force
    assert abs(xk) < 1e-6


def test_event_model_sticks_with_constant_residual_and_breaks_away() -> None:
    ev = EventFriction(CHAR)
    trace = mass_spring(ev, M, 100.0, 2e-3, 2.0, H)
    stuck_speeds = []
    ev2 = EventFriction(CHAR)
    x = v = xd = 0.0
    for _ in range(round(2.0 / H)):
        fc = 100.0 * (xd - x)
        f = ev2.step(v, 1.0, fc, H)
        if ev2.stuck:
            stuck_speeds.append(v)
            assert f == fc  # holds a_rel = 0
        x += H * v
        v += H * (fc - f) / M
        xd += H * 2e-3
    peaks = max(f for _, f, _ in trace)
    assert peaks <= F_STICK + 1e-12
    assert min(f for v, f, _ in trace if abs(v) > 1e-3) == pytest.approx(F_SLIP)
    # the residual speed after a stick event is held, not reset to zero
    assert any(s != 0.0 for s in stuck_speeds)


def test_rotational_clutch_uses_eq6_capacity() -> None:
    n, ri, ra, mu_s, mu_k, fn = 6, 0.07, 0.09, 0.13, 0.11, 8000.0
    geometry = n * (ri + ra) / 2.0
    char = FrictionCharacteristic(mu_s, LookupTable.constant(mu_k), geometry=geometry)
    t_stick = clutch_capacity_nm(n, ri, ra, mu_s, fn)
    t_slip = clutch_capacity_nm(n, ri, ra, mu_k, fn)
    assert char.stick_limit(fn) == pytest.approx(t_stick)
    inertia = 0.05
    k_pi = 0.6 * inertia / H
    # v0+ above the ~T/K_PI speed the sudden torque step below causes
    params = KpkiParams(k_pi=k_pi, v0_plus=2 * t_stick / k_pi, v0_minus=t_stick / k_pi / 50)
    # below capacity: stuck
    kp = KpkiFriction(params, char)
    w = 0.0
    for _ in range(3000):
        t = kp.step(w, fn, H)
        w += H * (0.9 * t_stick - t) / inertia
    assert abs(w) < 1e-6
    assert kp.mode is FrictionMode.STICK
    # above capacity: slides with the slip capacity
    kp.reset()
    w = 0.0
    for _ in range(3000):
        t = kp.step(w, fn, H)
        w += H * (1.1 * t_stick - t) / inertia
    assert kp.mode is FrictionMode.SLIP
    assert t == pytest.approx(t_slip)


def test_open_clutch_transmits_nothing() -> None:
    kp = KpkiFriction(KpkiParams(), CHAR)
    for _ in range(100):
        assert kp.step(5.0, 0.0, H) == 0.0


def test_clutch_capacity_rejects_bad_geometry() -> None:
    with pytest.raises(ValueError, match="n_surfaces"):
        clutch_capacity_nm(0, 0.07, 0.09, 0.1, 1.0)
    with pytest.raises(ValueError, match="r_inner"):
        clutch_capacity_nm(4, 0.1, 0.09, 0.1, 1.0)


def test_tanh_rejects_non_positive_v0() -> None:
    with pytest.raises(ValueError, match="v0"):
        TanhFriction(0.0, CHAR)
