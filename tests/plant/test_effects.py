"""The non-ideal effects: each model against its equation, and the kernel with all of them."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.plant.effects import (
    DragParams,
    EffectsParams,
    FrictionCharacteristicParams,
    LossParams,
    OilParams,
    ShaftParams,
    SupplyParams,
    pack_effects,
)
from bench_server.plant.efficiency import efficiency_table, gear_efficiency, rolling_power
from bench_server.plant.kernel import FastBench, ReferenceBench
from bench_server.plant.models import effects as c
from bench_server.plant.models.actuator import AV_S
from bench_server.plant.models.losses import drag_torque
from bench_server.plant.models.oil import oil_temperature, walther
from bench_server.plant.models.pure import python
from bench_server.plant.ports import PlantInputs
from tests.plant.test_kernel_units import gear_cmd

if TYPE_CHECKING:
    from pathlib import Path

    from bench_server.plant.bench import BenchParams

WALTHER, DRAG, THERMAL = python(walther), python(drag_torque), python(oil_temperature)
ALL_ON = EffectsParams(
    OilParams(True), DragParams(True), LossParams(True), SupplyParams(True), ShaftParams(True),
    FrictionCharacteristicParams(True),
)  # fmt: skip


def with_effects(p: BenchParams, **on: object) -> BenchParams:
    return replace(p, effects=replace(EffectsParams(), **on))


# -- oil -----------------------------------------------------------------------------


@pytest.mark.parametrize(("t_c", "nu"), [(20, 39.4), (40, 18.0), (60, 9.7), (80, 6.0), (100, 4.1)])
def test_walther_fit_reproduces_the_fluid_table_within_1_5_percent(t_c: float, nu: float) -> None:
    assert WALTHER(t_c, 8.9928, 3.5614) == pytest.approx(nu, rel=0.015)


def test_walther_is_the_astm_d341_form() -> None:
    v = WALTHER(55.0, 8.0, 3.1)
    assert math.log10(math.log10(v + 0.7)) == pytest.approx(8.0 - 3.1 * math.log10(328.15), 1e-12)


def test_one_thermal_cycle_integrates_losses_and_the_conditioning_with_its_limit() -> None:
    fx = np.zeros(c.X_COLUMNS)
    fx[[c.X_COIL, c.X_TSET, c.X_KCOND, c.X_PHEAT, c.X_PCOOL]] = 2000.0, 80.0, 500.0, 3000.0, 800.0
    env = np.zeros(c.N_COLUMNS)
    env[c.N_TOIL], env[c.N_EFRIC], env[c.N_EMESH] = 81.0, 1.5, 0.5  # J in one 1 ms cycle
    THERMAL(fx, env, 1e-3)
    # P_loss = 2000 W, P_cond = 500 W/K * 1 K = 500 W
    assert env[c.N_TOIL] == pytest.approx(81.0 + 1e-3 * (2000.0 - 500.0) / 2000.0, rel=1e-15)
    assert (env[c.N_PFRIC], env[c.N_PMESH], env[c.N_PCOND]) == (1500.0, 500.0, 500.0)
    assert env[c.N_EFRIC] == env[c.N_EMESH] == 0.0
    env[c.N_TOIL] = 90.0  # 10 K above: 5 kW asked, the cooler gives 800 W
    THERMAL(fx, env, 1e-3)
    assert env[c.N_PCOND] == 800.0
    env[c.N_TOIL] = 20.0  # 60 K below: the heater's 3 kW
    THERMAL(fx, env, 1e-3)
    assert env[c.N_PCOND] == -3000.0


def test_the_sump_settles_at_the_set_point_and_the_plc_tag_moves_it(
    real_params: BenchParams,
) -> None:
    p = replace(real_params, effects=replace(real_params.effects,
                oil=replace(real_params.effects.oil, capacity_j_k=200.0)))  # fmt: skip
    b = FastBench(p)
    b.reset("3", 50.0, 12.0)
    u = PlantInputs(gear_cmd(p, "3"), True, True, 20.0, 50.0)
    b.set_oil_set_point(60.0)
    for _ in range(3000):
        o = b.step(u)
    # steady state: P_loss = k (T - T_set) -> T a little above the set point
    p_loss = b.state.env[0, c.N_PFRIC] + b.state.env[0, c.N_PMESH]
    k_c = p.effects.oil.conditioning_w_k
    assert o.oil_temperature_c == pytest.approx(60.0 + p_loss / k_c, abs=0.05)


# -- drag ----------------------------------------------------------------------------


def test_drag_is_petroffs_law_below_the_aeration_speed_and_falls_above() -> None:
    visc, rho_nu = 2.6, 850.0 * 6e-6
    assert DRAG(visc, rho_nu, 100.0, 150.0, 1.0) == rho_nu * visc * 100.0
    assert DRAG(visc, rho_nu, -100.0, 150.0, 1.0) == -rho_nu * visc * 100.0
    at_c = DRAG(visc, rho_nu, 150.0, 150.0, 1.0)
    assert DRAG(visc, rho_nu, 300.0, 150.0, 1.0) == pytest.approx(at_c, rel=1e-15)  # k = 1: flat
    assert DRAG(visc, rho_nu, 300.0, 150.0, 2.0) == pytest.approx(at_c / 2.0, rel=1e-15)


def test_drag_coefficient_is_the_flooded_gap_integral(real_params: BenchParams) -> None:
    _, dr, _, _ = pack_effects(real_params)
    e = real_params.elements[0]
    h = real_params.effects.drag.clearance_m
    expected = math.pi * e.n_surfaces * (e.r_outer_m**4 - e.r_inner_m**4) / (2.0 * h)
    assert dr[0, c.D_VISC] == pytest.approx(expected, rel=1e-15)


# -- losses --------------------------------------------------------------------------


def test_the_direct_gear_rolls_no_power_and_first_rolls_the_most(bench_params: BenchParams) -> None:
    tr = bench_params.train
    direct = next(g for g, v in tr.gears.items() if v.ratio == 1)
    assert list(rolling_power(tr, direct)) == [0.0] * len(tr.spec.sets)
    assert gear_efficiency(tr, direct, [0.97] * 4) == 1.0
    etas = {g: gear_efficiency(tr, g, [0.97] * 4) for g in tr.gears}
    assert min(etas, key=etas.__getitem__) == "R"
    assert all(0.9 < e <= 1.0 for e in etas.values())
    table = efficiency_table(tr, [0.97] * 4)
    bits = sum(1 << tr.element_names.index(e) for e in tr.gears["3"].elements)
    assert table[bits] == etas["3"]
    assert table[0] == 1.0


def test_mesh_loss_takes_exactly_one_minus_eta_of_the_input_torque(
    bench_params: BenchParams,
) -> None:
    lo = LossParams(True, spin_torque_nm=0.0, spin_viscous_nm_s=0.0, pump_displacement_m3=0.0)
    p = with_effects(bench_params, losses=lo)
    b = FastBench(p)
    b.reset("3", 100.0, 12.0)
    u = PlantInputs(gear_cmd(p, "3"), True, True, 80.0, 100.0)
    for _ in range(1500):
        o = b.step(u)
    ideal = FastBench(bench_params)
    ideal.reset("3", 100.0, 12.0)
    for _ in range(1500):
        oi = ideal.step(u)
    eta = gear_efficiency(p.train, "3", [0.97] * 4)
    # the ideal bench's constant drag stays; the mesh loss removes (1 - eta) T_in on top
    ratio = float(p.train.gears["3"].ratio)
    assert oi.t_out_nm - o.t_out_nm == pytest.approx(ratio * (1.0 - eta) * 80.0, rel=2e-3)


# -- supply --------------------------------------------------------------------------


def _fill_time(p: BenchParams, w_out: float, pump: bool) -> float:
    """Seconds from the command until K27 (the on-coming element of 3->4) covers its gap."""
    b = FastBench(p)
    b.reset("3", w_out, 12.0)
    u = PlantInputs(gear_cmd(p, "4"), pump, True, 0.0, w_out)
    k = p.train.element_names.index("K27")
    for n in range(1, 5000):
        b.step(u)
        if b.state.actuator[0, k, AV_S] >= 1.0:
            return n * p.cycle_s
    return math.inf


def test_a_short_supply_fills_slower_and_the_input_speed_restores_it(
    bench_params: BenchParams,
) -> None:
    su = SupplyParams(True, electric_pump_m3_s=0.0)
    p = with_effects(bench_params, supply=su)
    t_gap = p.elements[0].actuator.t_gap_s
    fast = _fill_time(p, 100.0, pump=False)  # input 231 rad/s: the pump delivers plenty
    slow = _fill_time(p, 6.5, pump=False)  # input 15 rad/s: less than the fill asks for
    assert fast == pytest.approx(t_gap, abs=2e-3)
    assert slow > 1.5 * t_gap
    with_aux = with_effects(bench_params, supply=SupplyParams(True))
    assert _fill_time(with_aux, 2.0, pump=True) == pytest.approx(t_gap, abs=2e-3)


def test_no_pump_turning_no_pressure(bench_params: BenchParams) -> None:
    p = with_effects(bench_params, supply=SupplyParams(True))
    b = FastBench(p)
    b.reset(None, 0.0)
    u = PlantInputs(gear_cmd(p, "3"), False, False, 0.0, 0.0)
    for _ in range(500):
        o = b.step(u)
    assert o.line_pressure_bar < 1e-3
    assert max(o.pressures_bar) < 0.25  # at most the base pressure it started from


def test_an_actuator_never_exceeds_the_line_pressure(bench_params: BenchParams) -> None:
    p = with_effects(bench_params, supply=SupplyParams(True, line_pressure_bar=8.0))
    b = FastBench(p)
    b.reset("3", 100.0, 8.0)
    u = PlantInputs(gear_cmd(p, "3"), True, True, 20.0, 100.0)  # commands 12 bar
    for _ in range(800):
        o = b.step(u)
        assert max(o.pressures_bar) <= o.line_pressure_bar + 1e-9


# -- shafts --------------------------------------------------------------------------


def test_a_steady_torque_twists_the_output_shaft_by_t_over_k(bench_params: BenchParams) -> None:
    p = with_effects(bench_params, shafts=ShaftParams(True))
    b = FastBench(p)
    b.reset("3", 100.0, 12.0)
    u = PlantInputs(gear_cmd(p, "3"), True, True, 60.0, 100.0)
    for _ in range(2500):
        o = b.step(u)
    twist = b.state.env[0, c.N_PHIOUT]
    assert -twist * p.effects.shafts.output_stiffness_nm_rad == pytest.approx(o.t_out_nm, rel=1e-3)
    assert o.w_dyno_out_rad_s == pytest.approx(100.0, abs=1e-3)


def test_a_twisted_output_shaft_rings_at_an_eigenfrequency_of_the_chain(
    bench_params: BenchParams,
) -> None:
    # soft shafts: the stuck elements' kpki loop holds like a spring of ~1e5 N*m/rad itself
    # (K_S / Ti), which stiff shafts would see in series (docs/models.md)
    sh = ShaftParams(True, 5000.0, 0.0, 2000.0, 0.0)
    p = with_effects(bench_params, shafts=sh)
    b = FastBench(p)
    b.reset("3", 0.0, 12.0)
    b.state.env[0, c.N_PHIOUT] = 1e-2  # 20 N*m of twist, drives off: free vibration
    twist = []
    u = PlantInputs(gear_cmd(p, "3"), True, False, 0.0, 0.0)
    for _ in range(2000):
        b.step(u)
        twist.append(b.state.env[0, c.N_PHIOUT])
    spec = np.abs(np.fft.rfft(np.asarray(twist) - np.mean(twist)))
    f_peak = np.fft.rfftfreq(len(twist), p.cycle_s)[int(np.argmax(spec))]
    # the chain input rotor - k_in - transmission - k_out - output rotor, all referred to the
    # output shaft (speeds per unit output speed in 3rd)
    g = p.train.gears["3"]
    speeds = np.array([float(v) for v in g.shaft_speeds])[list(p.train.coordinates)]
    w = speeds / speeds[1]
    ratio = float(g.ratio)
    j = np.diag([p.input_dyno.inertia_kg_m2 * ratio**2, float(w @ b.mx.m @ w),
                 p.output_dyno.inertia_kg_m2])  # fmt: skip
    k_in, k_out = sh.input_stiffness_nm_rad * ratio**2, sh.output_stiffness_nm_rad
    k = np.array([[k_in, -k_in, 0.0], [-k_in, k_in + k_out, -k_out], [0.0, -k_out, k_out]])
    lam = np.linalg.eigvals(np.linalg.solve(j, k)).real
    modes = sorted(math.sqrt(v) / (2.0 * math.pi) for v in lam if v > 1e-6)
    assert min(abs(f_peak - f) for f in modes) <= 0.5  # the FFT's resolution: 0.5 Hz


# -- all effects: the compiled kernel is its readable reference ----------------------


def test_kernel_with_every_effect_is_the_uncompiled_reference_bit_for_bit(
    bench_params: BenchParams,
) -> None:
    p = replace(bench_params, effects=ALL_ON)
    f, r = FastBench(p), ReferenceBench(p)
    for x in (f, r):
        x.reset("3", 100.0, 12.0)
    for n in range(120):  # a 3->4 shift, then the electric pump off
        u = PlantInputs(gear_cmd(p, "3" if n < 20 else "4"), n < 100, True, 50.0, 100.0)
        assert f.step(u) == r.step(u)
    for name in f.state._fields:
        assert np.array_equal(getattr(f.state, name), getattr(r.state, name)), name


# -- defects of the effects ----------------------------------------------------------


def test_dragging_clutch_and_worn_pump_change_only_their_parameter(
    real_params: BenchParams,
) -> None:
    from bench_server.plant.defects import Defect, apply

    p = apply(real_params, [Defect("dragging_clutch", "K81"), Defect("worn_pump", "pump", 0.4)])
    k = p.train.element_names.index("K81")
    _, dr0, _, _ = pack_effects(real_params)
    fx, dr, _, _ = pack_effects(p)
    assert dr[k, c.D_VISC] == pytest.approx(4.0 * dr0[k, c.D_VISC], rel=1e-15)
    others = [j for j in range(len(p.elements)) if j != k]
    assert np.array_equal(dr[others], dr0[others])
    assert fx[c.X_ETAV] == pytest.approx(0.4 * real_params.effects.supply.volumetric_efficiency)
    assert p.elements == real_params.elements
    with pytest.raises(ValueError, match="worn_pump needs element = \"pump\", got 'K81'"):
        apply(real_params, [Defect("worn_pump", "K81")])


def test_an_element_can_have_its_own_friction_characteristic(tmp_path: Path) -> None:
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.core.errors import ConfigError

    path = tmp_path / "bench.toml"
    path.write_text(
        "[friction_characteristic.elements.K81]\n"
        "mu_static = 0.14\nspeed_rad_s = [0.0, 50.0]\nmu = [0.12, 0.15]\n"
    )
    p = load_bench_params(load_config(path), path)
    k = p.train.element_names.index("K81")
    assert (p.elements[k].mu_static, p.elements[k].mu_slip.y) == (0.14, (0.12, 0.15))
    others = [e for i, e in enumerate(p.elements) if i != k]
    assert {(e.mu_static, e.mu_slip.y) for e in others} == {(0.12, (0.11, 0.12, 0.13, 0.135))}
    path.write_text("[friction_characteristic.elements.K99]\nmu_static = 0.1\n"
                    "speed_rad_s = [0.0]\nmu = [0.1]\n")  # fmt: skip
    with pytest.raises(ConfigError) as err:
        load_bench_params(load_config(path), path)
    assert err.value.field == "friction_characteristic.elements.K99"
    assert "not an element of the transmission" in err.value.reason


def test_a_weak_park_spring_drops_slower_and_lowers_the_ratchet_speed(
    real_params: BenchParams,
) -> None:
    from bench_server.plant.defects import Defect, apply

    good = real_params.park
    bad = apply(real_params, [Defect("weak_park_spring", "park")]).park
    assert bad.spring_force_n == pytest.approx(0.3 * good.spring_force_n)
    assert bad.drop_time_s == pytest.approx(good.drop_time_s / math.sqrt(0.3))
    assert bad.ratchet_speed_rad_s < 6.0 < good.ratchet_speed_rad_s  # the plan's crawl speed
