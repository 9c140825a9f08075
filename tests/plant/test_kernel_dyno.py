"""The kernel's dynamometers, one substep at a time, against the equations of plant/dyno.py.

Input machine: demand = set torque limited to +-T_max, then to the speed limiter's band
``-k (w_max + w) <= T <= k (w_max - w)``; output machine: PI on ``w_set - w`` with LimPID
anti-windup (Ni = 0.9), limited to +-T_max.  Both follow their demand through a first-order
lag; disabled drives demand zero and clear the PI integrator.  The torque a substep applies
is the lag's value at its start.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from tests.helpers import scopes
from tests.plant.kernel_probe import dyno_substep, one_substep_params

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

H = 1e-4
NI = 0.9


@pytest.fixture(scope=scopes.module)
def params(bench_params: BenchParams) -> BenchParams:
    return one_substep_params(bench_params)


@pytest.fixture(params=["kernel", "reference"])
def engine(request: pytest.FixtureRequest) -> str:
    """The kernel the server runs, and the reference engine (its functions uncompiled)."""
    return str(request.param)


def input_demand(p: BenchParams, t_set: float, w: float) -> float:
    d = p.input_dyno
    dem = max(-d.torque_max_nm, min(d.torque_max_nm, t_set))
    hi = d.speed_limiter_nm_s_rad * (d.speed_max_rad_s - w)
    lo = -d.speed_limiter_nm_s_rad * (d.speed_max_rad_s + w)
    return max(lo, min(hi, dem))


@pytest.mark.parametrize(
    ("t_set", "w_in"),
    [
        (50.0, 100.0),  # inside every limit
        (1e4, 100.0),  # above +T_max
        (-1e4, 100.0),  # below -T_max
        (300.0, 690.0),  # the limiter's upper edge: 20 * (700 - 690) = 200 N*m
        (-300.0, -695.0),  # the lower edge: -20 * (700 - 695) = -100 N*m
        (50.0, 720.0),  # over speed: the limiter brakes (-400 N*m, then clamped by lo)
    ],
)
def test_input_machine_demand_and_lag(
    params: BenchParams, engine: str, t_set: float, w_in: float
) -> None:
    d = params.input_dyno
    t0 = 30.0
    t_in, _t_out, _x, applied, _ = dyno_substep(
        params, w_in, 0.0, (t0, 0.0, 0.0), True, t_set, 0.0, engine
    )
    dem = input_demand(params, t_set, w_in)
    assert applied == t0
    assert t_in == pytest.approx(t0 + H * (dem - t0) / d.torque_time_constant_s, rel=1e-12)


def test_input_limits_are_the_configured_ones(params: BenchParams) -> None:
    d = params.input_dyno
    assert (d.torque_max_nm, d.speed_max_rad_s, d.speed_limiter_nm_s_rad) == (400.0, 700.0, 20.0)
    assert input_demand(params, 300.0, 690.0) == 200.0
    assert input_demand(params, -300.0, -695.0) == -100.0


@pytest.mark.parametrize(
    ("w_set", "w_out", "x0"),
    [
        (100.0, 99.0, 0.2),  # linear: u = kp (e + x)
        (100.0, 0.0, 0.0),  # saturated at +T_max: kp * 100 = 6000 > 3000
        (-100.0, 0.0, 0.0),  # saturated at -T_max
        (100.0, 100.0, -0.5),  # no error, integrator alone
    ],
)
def test_output_machine_pi_with_anti_windup_and_lag(
    params: BenchParams, engine: str, w_set: float, w_out: float, x0: float
) -> None:
    d = params.output_dyno
    t0 = -20.0
    _t_in, t_out, x, _, applied = dyno_substep(
        params, 0.0, w_out, (0.0, t0, x0), True, 0.0, w_set, engine
    )
    e = w_set - w_out
    u = d.kp_nm_s_rad * (e + x0)
    dem = max(-d.torque_max_nm, min(d.torque_max_nm, u))
    assert applied == t0
    assert x == pytest.approx(x0 + H * (e + (dem - u) / (d.kp_nm_s_rad * NI)) / d.ti_s, rel=1e-12)
    assert t_out == pytest.approx(t0 + H * (dem - t0) / d.torque_time_constant_s, rel=1e-12)


def test_disabled_drives_demand_zero_and_clear_the_integrator(
    params: BenchParams, engine: str
) -> None:
    di, do = params.input_dyno, params.output_dyno
    t_in, t_out, x, a_in, a_out = dyno_substep(
        params, 100.0, 50.0, (40.0, -30.0, 0.7), False, 80.0, 100.0, engine
    )
    assert (a_in, a_out) == (40.0, -30.0)
    assert x == 0.0
    assert t_in == pytest.approx(40.0 - H * 40.0 / di.torque_time_constant_s, rel=1e-12)
    assert t_out == pytest.approx(-30.0 + H * 30.0 / do.torque_time_constant_s, rel=1e-12)
