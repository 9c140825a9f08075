"""Park lock: seats only in a gap below w_max, ratchets per pitch above, holds, releases."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.plant.kernel import BatchBench, FastBench, ReferenceBench
from bench_server.plant.models.park_lock import (
    PARK_ENGAGED,
    PARK_OUT,
    PARK_STATES,
    PARK_TIP,
    PV_BLOCKED,
    PV_LOCK,
    PV_PHI,
    PV_STATE,
    park_coeffs,
    park_lock,
)
from bench_server.plant.models.pure import uncompiled
from bench_server.plant.park_lock import ParkLockParams
from bench_server.plant.ports import PlantInputs

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

PARK = ParkLockParams(enabled=True)
W_MAX = PARK.ratchet_speed_rad_s  # 10 rad/s
PITCH = 2.0 * math.pi / PARK.teeth


@pytest.fixture
def parked(bench_params: BenchParams) -> BenchParams:
    return replace(bench_params, park=PARK)


def coast(ne: int, park: bool = True, pump: bool = True) -> PlantInputs:
    """Drives off (the output coasts), valves closed, P commanded or not."""
    return PlantInputs((0.0,) * ne, pump, False, 0.0, 0.0, park_request=park)


def spinning(bench: FastBench, w: float, phi: float = 0.0) -> FastBench:
    bench.reset()
    bench.state.q[0, 1] = w
    bench.state.park[0, PV_PHI] = phi
    return bench


def test_seats_below_w_max_without_a_ratchet(parked: BenchParams) -> None:
    b = spinning(FastBench(parked), 0.9 * W_MAX)
    outs = [b.step(coast(b.ne)) for _ in range(200)]
    assert outs[-1].park_engaged
    assert outs[-1].park_state == "engaged"
    assert all(o.park_ratchet_count == 0 for o in outs)
    # it seated in the first gap (entered at its start), within one pitch of travel
    lock = b.state.park[0, PV_LOCK]
    assert 0.0 < lock < PARK.gap_angle_rad
    assert abs(outs[-1].w_out_rad_s) < 1.0  # the contact stopped the shaft


def test_waits_on_the_tooth_tip_until_a_gap_comes(parked: BenchParams) -> None:
    b = spinning(FastBench(parked), 0.0, phi=0.5 * (PARK.gap_angle_rad + PITCH))  # on a tooth
    for _ in range(100):
        out = b.step(coast(b.ne))
    assert out.park_state == "tip"
    assert not out.park_engaged
    b.state.q[0, 1] = 1.0  # turn slowly: the next gap starts at one pitch
    for _ in range(800):
        out = b.step(coast(b.ne))
        if out.park_engaged:
            break
    assert out.park_engaged
    assert PITCH < b.state.park[0, PV_LOCK] < PITCH + PARK.gap_angle_rad


@pytest.mark.parametrize("w", [1.3 * W_MAX, 2.0 * W_MAX, -1.5 * W_MAX])
def test_ratchets_once_per_pitch_above_w_max(parked: BenchParams, w: float) -> None:
    b = spinning(FastBench(parked), w)
    outs = [b.step(coast(b.ne)) for _ in range(400)]
    assert not any(o.park_engaged for o in outs)
    pitches = abs(b.state.park[0, PV_PHI]) / PITCH
    n = outs[-1].park_ratchet_count
    assert n > 0
    assert math.floor(pitches) - 1 <= n <= math.ceil(pitches)
    # each throw-out is one impulse against the motion: the shaft slows
    assert 0.0 < abs(outs[-1].w_out_rad_s) < abs(w)


def test_holds_the_rated_torque_without_slip(parked: BenchParams) -> None:
    """The output machine pushes against the seated pawl: the twist stays bounded."""
    b = spinning(FastBench(parked), 0.0, phi=0.5 * PARK.gap_angle_rad)
    for _ in range(30):
        b.step(coast(b.ne))
    assert b.outputs().park_engaged
    lock = b.state.park[0, PV_LOCK]
    push = PlantInputs((0.0,) * b.ne, True, True, 0.0, 5.0, park_request=True)
    held = 0.0
    for _ in range(2000):
        out = b.step(push)
        held = max(held, -out.park_torque_nm)
        twist = b.state.park[0, PV_PHI] - lock
        assert out.park_engaged
        assert twist <= 0.5 * PARK.backlash_rad + held / PARK.stiffness_nm_rad + 1e-3
        if held > 900.0:
            break
    assert held > 880.0  # 2.5 t on a 30 % grade


def engaged_state(torque_nm: float) -> np.ndarray:
    """A seated pawl twisted to hold ``torque_nm`` (at rest, lock angle 0)."""
    pv = np.zeros(PARK_STATES)
    pv[PV_STATE] = PARK_ENGAGED
    pv[PV_PHI] = 0.5 * PARK.backlash_rad + torque_nm / PARK.stiffness_nm_rad
    return pv


@pytest.mark.parametrize("fn", [park_lock, uncompiled(park_lock)], ids=["compiled", "python"])
def test_release_needs_the_actuator_to_beat_spring_and_flank_friction(fn: object) -> None:
    pc = park_coeffs(PARK)
    limit = PARK.release_limit_nm  # (F_act - F_spring) r / mu = 983 N*m
    assert limit == pytest.approx(983.33, abs=0.01)
    below, above = engaged_state(0.95 * limit), engaged_state(1.05 * limit)
    t = fn(pc, below, 0.0, False, True, 1e-4)  # type: ignore[operator]
    assert below[PV_STATE] == PARK_OUT
    assert t == 0.0
    t = fn(pc, above, 0.0, False, True, 1e-4)  # type: ignore[operator]
    assert above[PV_STATE] == PARK_ENGAGED
    assert above[PV_BLOCKED] == 1.0
    assert t == pytest.approx(-1.05 * limit, rel=1e-9)
    # the load falls: the same command now releases
    above[PV_PHI] = 0.5 * PARK.backlash_rad + 0.5 * limit / PARK.stiffness_nm_rad
    fn(pc, above, 0.0, False, True, 1e-4)  # type: ignore[operator]
    assert above[PV_STATE] == PARK_OUT
    assert above[PV_BLOCKED] == 0.0


def test_no_release_without_oil_and_emergency_p_on_pump_loss(parked: BenchParams) -> None:
    b = spinning(FastBench(parked), 0.0, phi=0.05)
    for _ in range(40):
        out = b.step(coast(b.ne, park=False, pump=False))  # not P commanded, oil lost
    assert out.park_engaged  # the spring engaged P
    b2 = spinning(FastBench(parked), 0.0, phi=0.05)
    for _ in range(40):
        out = b2.step(coast(b2.ne, park=False, pump=True))
    assert out.park_state == "out"


def test_pawl_lifts_when_p_is_withdrawn_before_it_seats() -> None:
    pc, pv = park_coeffs(PARK), np.zeros(PARK_STATES)
    pv[PV_PHI] = 1.0  # on a tooth
    park_lock(pc, pv, 0.0, True, True, 1e-4)
    assert pv[PV_STATE] == PARK_TIP
    park_lock(pc, pv, 0.0, False, True, 1e-4)
    assert pv[PV_STATE] == PARK_OUT


def _run_both(params: BenchParams, w: float, inputs: list[PlantInputs]) -> None:
    ref, fast = ReferenceBench(params), FastBench(params)
    for bench in (ref, fast):
        spinning(bench, w)
    for inp in inputs:
        a, b = ref.step(inp), fast.step(inp)
        assert a == b  # every field, bit for bit
    np.testing.assert_array_equal(ref.state.park, fast.state.park)
    np.testing.assert_array_equal(ref.state.q, fast.state.q)


def test_compiled_equals_uncompiled_bit_for_bit_ratcheting(parked: BenchParams) -> None:
    ne = len(parked.elements)
    _run_both(parked, 2.0 * W_MAX, [coast(ne)] * 60)


def test_compiled_equals_uncompiled_bit_for_bit_seat_hold_release(parked: BenchParams) -> None:
    ne = len(parked.elements)
    push = PlantInputs((0.0,) * ne, True, True, 0.0, 3.0, park_request=True)
    pull = PlantInputs((0.0,) * ne, True, True, 0.0, 3.0, park_request=False)
    _run_both(parked, 0.5 * W_MAX, [coast(ne)] * 30 + [push] * 30 + [pull] * 10)


def test_disabled_park_lock_leaves_every_figure_unchanged(bench_params: BenchParams) -> None:
    """Disabled, P commands and odd park parameters change nothing, bit for bit."""
    odd = replace(bench_params, park=ParkLockParams(enabled=False, teeth=3, drop_time_s=1e-4))
    a, b = FastBench(bench_params), FastBench(odd)
    a.reset("3", 50.0)
    b.reset("3", 50.0)
    on = tuple(562.5 if n in bench_params.train.gears["3"].elements else 0.0
               for n in bench_params.train.element_names)  # fmt: skip
    for c in range(200):
        oa = a.step(PlantInputs(on, c < 150, True, 50.0, 50.0))
        ob = b.step(PlantInputs(on, c < 150, True, 50.0, 50.0, park_request=True))
        assert oa == ob
    assert not b.state.park.any()
    defaults = {f.name: f.default for f in fields(ob) if f.name.startswith("park_")}
    assert {n: getattr(ob, n) for n in defaults} == defaults


def test_a_batch_runs_each_bench_as_alone_with_its_own_p_command(parked: BenchParams) -> None:
    """Two benches, one with P and one without: each is the single bench bit for bit."""
    batch = BatchBench(parked, 2)
    singles = [spinning(FastBench(parked), 0.5 * W_MAX) for _ in range(2)]
    batch.state.q[:, 1] = 0.5 * W_MAX
    ne = len(parked.elements)
    for c in range(80):
        inputs = [coast(ne, park=True), coast(ne, park=c < 40)]
        outs = batch.step_all(inputs)
        assert outs == [singles[0].step(inputs[0]), singles[1].step(inputs[1])]
    assert outs[0].park_engaged
    assert not outs[1].park_engaged  # seated, then released (not P, unloaded)
