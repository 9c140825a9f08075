"""``experiment drag``: the drag model over slip speed at 40/80 degC and the drag test per gear."""

from __future__ import annotations

import math

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.experiments.drag import SPEEDS
from tests.cli.test_plant_experiments import GEARS, cli_json


@pytest.fixture(scope="module")
def drag() -> dict:
    return cli_json("experiment", "drag", "--json")


def test_drag_is_higher_cold_at_every_slip_speed(drag: dict) -> None:
    assert drag["higher_when_cold"] is True
    cold, warm = drag["temperatures_c"]["40"], drag["temperatures_c"]["80"]
    assert cold["viscosity_mm2_s"] > 2.5 * warm["viscosity_mm2_s"]
    assert cold["total_drag_nm"][0] == warm["total_drag_nm"][0] == 0.0  # no slip, no drag
    for c, w in zip(cold["total_drag_nm"][1:], warm["total_drag_nm"][1:], strict=True):
        assert c > w > 0.0


def test_element_drag_is_petroff_below_the_aeration_speed(drag: dict) -> None:
    p = load_bench_params(load_config())
    d, o = p.effects.drag, p.effects.oil
    e = p.elements[0]
    warm = drag["temperatures_c"]["80"]
    rho, nu = o.density_40c_kg_m3 - o.density_slope_kg_m3_k * 40.0, warm["viscosity_mm2_s"]
    i = SPEEDS.index(100.0)
    visc = math.pi * e.n_surfaces * (e.r_outer_m**4 - e.r_inner_m**4) / (2.0 * d.clearance_m)
    assert warm["element_drag_nm"][e.name][i] == pytest.approx(rho * nu * 1e-6 * visc * 100.0)
    # above the onset (k = 1) the drag stays at its value there
    j, k = SPEEDS.index(150.0), SPEEDS.index(600.0)
    assert warm["element_drag_nm"][e.name][k] == pytest.approx(warm["element_drag_nm"][e.name][j])


def test_the_drag_test_takes_torque_in_every_gear_and_more_when_cold(drag: dict) -> None:
    cold, warm = (
        drag["temperatures_c"]["40"]["drag_test"],
        drag["temperatures_c"]["80"]["drag_test"],
    )
    assert list(warm) == ["N", *GEARS]
    for g in GEARS:
        assert warm[g]["input_speed_rad_s"] == pytest.approx(150.0, abs=0.1)
        # the pump alone at 20 bar takes 4.5 N*m at the input
        assert 4.5 < warm[g]["input_torque_equivalent_nm"] < cold[g]["input_torque_equivalent_nm"]
    assert warm["N"]["output_torque_nm"] < 0.0  # in neutral the output machine drives the drag
