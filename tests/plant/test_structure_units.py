"""Start states, argument checks and the gear train's structure checks and sign convention."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.plant.dyno import InputDynoParams, OutputDynoParams
from bench_server.plant.gearset import GearTrain, GearTrainError, GearTrainSpec
from bench_server.plant.hydraulics import ActuatorState
from bench_server.plant.kernel import ReferenceBench
from bench_server.plant.lookup import LookupTable
from bench_server.plant.models.actuator import pt2
from bench_server.plant.models.dyno import (
    D_TIN,
    D_TOUT,
    D_XOUT,
    DYNO_STATES,
    dyno_coeffs,
    input_machine,
    output_machine,
)
from bench_server.plant.params import ActuatorParams, Pt2Params
from bench_server.plant.poles import euler_check, k_pi_min, kpki_poles
from bench_server.plant.ports import PlantInputs
from bench_server.plant.shift_element import ShiftElement

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams


def test_a_new_reference_bench_is_one_reset_to_rest(bench_params: BenchParams) -> None:
    fresh, reset = ReferenceBench(bench_params), ReferenceBench(bench_params)
    reset.reset()
    assert fresh.outputs() == reset.outputs()
    on = bench_params.train.gears["3"].elements
    cmd = tuple(562.5 if n in on else 0.0 for n in bench_params.train.element_names)
    for _ in range(5):
        inp = PlantInputs(cmd, True, True, 40.0, 10.0)
        assert fresh.step(inp) == reset.step(inp)


def test_reset_after_a_run_is_a_new_bench_on_both_engines(bench_params: BenchParams) -> None:
    """Torques, accelerations and losses go back to zero too (the kernel's reset clears them)."""
    from bench_server.plant.kernel import FastBench

    on = bench_params.train.gears["3"].elements
    cmd = tuple(562.5 if n in on else 0.0 for n in bench_params.train.element_names)
    ref, fast = ReferenceBench(bench_params), FastBench(bench_params)
    new = ReferenceBench(bench_params).outputs()
    assert (new.t_in_nm, new.t_out_nm, new.loss_power_w) == (0.0, 0.0, 0.0)
    for bench in (ref, fast):
        bench.reset("3", 100.0)
        for _ in range(20):
            out = bench.step(PlantInputs(cmd, True, True, 60.0, 100.0))
        assert out.t_in_nm != 0.0
        bench.reset()
        assert bench.outputs() == new
    ref.reset("3")  # default output speed 0: at rest, the gear's elements applied
    rest = ref.outputs()
    assert rest.w_out_rad_s == 0.0
    states = dict(zip(bench_params.train.element_names, rest.actuator_states, strict=True))
    assert {states[n] for n in on} == {"S3"}


def test_new_components_start_at_rest() -> None:
    # the kernel's functions, as the bench and the actuator run them
    w = Pt2Params(100.0, 0.9)
    w2, d = w.omega_rad_s**2, 2.0 * w.damping * w.omega_rad_s
    assert pt2(2.0, 0.0, 2.0, w2, d, 1e-4) == (2.0, 0.0)  # at rest at its input: stays
    dp = dyno_coeffs(InputDynoParams(), OutputDynoParams())
    dyn = np.zeros(DYNO_STATES)  # both machines at zero torque, integrator empty
    assert input_machine(dp, dyn, 0.0, True, 0.0, 1e-4) == 0.0
    assert output_machine(dp, dyn, 0.0, True, 0.0, 1e-4) == 0.0
    assert (dyn[D_TIN], dyn[D_TOUT], dyn[D_XOUT]) == (0.0, 0.0, 0.0)


def test_a_new_or_reset_shift_element_is_open(bench_params: BenchParams) -> None:
    p = bench_params.elements[0]
    el = ShiftElement(p)
    assert (el.f_normal_n, el.torque_nm) == (p.f_drag_n, 0.0)
    assert el.actuator.state == "S1"
    el.f_normal_n, el.torque_nm = 5e3, 12.0
    el.actuator.step(900.0, 1e-4)
    el.reset()
    assert (el.f_normal_n, el.torque_nm) == (p.f_drag_n, 0.0)
    assert (el.actuator.state, el.actuator.s) == ("S1", 0.0)
    assert el.normal_force_n() == p.f_drag_n


def test_shift_element_normal_force_once_the_gap_is_covered(bench_params: BenchParams) -> None:
    p = bench_params.elements[0]
    el = ShiftElement(p)
    el.actuator.reset(ActuatorState.S3, pressure_bar=10.0)
    excess = 10.0 - p.actuator.p_rs_apply_bar
    assert el.normal_force_n() == p.f_drag_n + p.piston_area_m2 * excess * 1e5
    el.actuator.reset(ActuatorState.S2, 0.5, pressure_bar=10.0)  # plunger still in the gap
    assert el.normal_force_n() == p.f_drag_n


def test_default_valve_is_linear_0_to_1000_ma_for_0_to_16_bar() -> None:
    assert ActuatorParams().valve == LookupTable((0.0, 1000.0), (0.0, 16.0))


def test_pole_helpers_refuse_non_positive_arguments() -> None:
    with pytest.raises(ValueError, match=r"h_s must be positive, got 0\.0"):
        euler_check((-1.0,), 0.0)
    for mass, ti in ((0.0, 1.0), (1.0, 0.0)):
        with pytest.raises(ValueError, match=f"mass and ti_s must be positive, got {mass}"):
            k_pi_min(mass, ti)
    with pytest.raises(ValueError, match="mass, k_pi and ti_s must be positive"):
        kpki_poles(0.1, 0.0, 2e-3)
    assert kpki_poles(0.1, 0.5, 2e-3)[0].real < 0.0  # a small gain is allowed
    assert k_pi_min(0.1, 2e-3) == pytest.approx(200.0)  # paper: K_PI > 200 for m = 0.1 kg


def test_euler_check_edges() -> None:
    h = 1e-3
    edge = euler_check((-2.0 / h,), h)  # |1 + h p| = 1: on the stability boundary, not inside
    assert not edge.stable
    assert not edge.no_sign_flip
    flip = euler_check((-1.0 / h,), h)  # h |p| = 1: stable, but the sign flips
    assert flip.stable
    assert not flip.no_sign_flip
    fine = euler_check((-0.5 / h,), h)
    assert (fine.stable, fine.no_sign_flip) == (True, True)
    assert fine.h_abs_p == pytest.approx((0.5,))


def spec_of(bench_params: BenchParams) -> GearTrainSpec:
    return bench_params.train.spec


def shafts_with(spec: GearTrainSpec, i: int, members: tuple[str, ...]) -> tuple:
    shafts = list(spec.shafts)
    shafts[i] = (shafts[i][0], members)
    return tuple(shafts)


def test_structure_errors_name_the_shaft(bench_params: BenchParams) -> None:
    spec = spec_of(bench_params)
    name0, mem0 = spec.shafts[0]
    name1, mem1 = spec.shafts[1]
    with pytest.raises(GearTrainError, match=f"shaft {name0}: unknown member 'X9'") as e:
        GearTrain(replace(spec, shafts=shafts_with(spec, 0, (*mem0, "X9"))))
    assert e.value.field == f"gearset.shafts.{name0}"
    twice = shafts_with(spec, 1, (*mem1, mem0[0]))
    with pytest.raises(
        GearTrainError, match=f"member {mem0[0]} sits on shafts {name0} and {name1}"
    ) as e:
        GearTrain(replace(spec, shafts=twice))
    assert e.value.field == f"gearset.shafts.{name1}"
    lost = shafts_with(spec, 0, mem0[1:])
    with pytest.raises(GearTrainError, match=f"members on no shaft: {mem0[0]}$") as e:
        GearTrain(replace(spec, shafts=lost))
    assert e.value.field == "gearset.shafts"


def test_dependent_planetary_sets_are_refused(bench_params: BenchParams) -> None:
    """A fifth set that copies the first adds no independent Willis constraint."""
    spec = spec_of(bench_params)
    n = len(spec.sets) + 1
    shafts = []
    for name, mems in spec.shafts:
        extra = tuple(f"{m[0]}{n}" for m in mems if m[1:] == "1")
        shafts.append((name, (*mems, *extra)))
    copy = replace(spec, sets=(*spec.sets, spec.sets[0]), shafts=tuple(shafts))
    with pytest.raises(
        GearTrainError, match=r"^the planetary sets' constraints are not independent$"
    ):
        GearTrain(copy)


def test_slip_is_first_shaft_minus_second(bench_params: BenchParams) -> None:
    """``w_rel = w(shafts[0]) - w(shafts[1])`` for a clutch, ``w(shaft)`` for a brake."""
    tr = bench_params.train
    q = np.array([3.0, -1.0, 0.5, 2.0])[: tr.dof]
    w = tr.G @ q
    index = {name: i for i, name in enumerate(tr.shaft_names)}
    for k, el in enumerate(tr.spec.elements):
        want = w[index[el.shafts[0]]] - (w[index[el.shafts[1]]] if el.kind == "clutch" else 0.0)
        assert float(tr.g[k] @ q) == pytest.approx(want, rel=1e-12, abs=1e-12), el.name
    assert any(el.kind == "clutch" for el in tr.spec.elements)
    assert tr.J.dtype == np.float64


def test_bench_params_refuse_other_elements_and_partial_substeps(bench_params: BenchParams) -> None:
    names = bench_params.train.element_names
    with pytest.raises(ValueError, match=r"^elements \('B05',") as e:
        replace(bench_params, elements=bench_params.elements[1:])
    assert str(e.value).endswith(f"do not match the gear train's {names}")
    for cycle_s in (1.05e-3, 0.0):  # 10.5 substeps; no substep at all
        with pytest.raises(ValueError, match=f"^cycle_s {cycle_s} is not a whole number"):
            replace(bench_params, cycle_s=cycle_s)
    assert replace(bench_params, cycle_s=2e-3).substeps == 20


@pytest.mark.parametrize(
    ("defect", "message"),
    [
        (("bogus", "K81", None), "unknown defect 'bogus'; defects: wrong_return_spring, "),
        (
            ("speed_sensor_dropout", "K81", None),
            r"needs a sensor \(input, output, intermediate\), got 'K81'$",
        ),
        (("speed_sensor_dropout", "input", 2.0), "^speed_sensor_dropout takes no factor$"),
        (("slow_fill", "X1", None), r"needs a shift element \(B08, B05, B06, K81, K38, K27\)"),
        (("slow_fill", "K81", 10.5), r"^slow_fill factor must be in \(0, 10\], got 10.5$"),
        (("slow_fill", "K81", 0.0), r"^slow_fill factor must be in \(0, 10\], got 0$"),
    ],
)
def test_defects_are_refused_with_the_reason(
    bench_params: BenchParams, defect: tuple, message: str
) -> None:
    from bench_server.plant.defects import Defect

    with pytest.raises(ValueError, match=message):
        Defect(*defect).checked(bench_params.train.element_names)


def test_defect_factors_at_the_bounds_and_after_a_sensor_dropout(bench_params: BenchParams) -> None:
    from bench_server.plant.defects import Defect, apply

    names = bench_params.train.element_names
    assert Defect("slow_fill", "K81", 10.0).checked(names).factor == 10.0
    k = names.index("K81")
    good = bench_params.elements[k].actuator
    bad = apply(bench_params, [Defect("speed_sensor_dropout", "input"), Defect("slow_fill", "K81")])
    assert bad.elements[k].actuator.t_gap_s == 2.0 * good.t_gap_s  # the dropout does not stop it
    spring = apply(bench_params, [Defect("wrong_return_spring", "K81", 1.5)]).elements[k].actuator
    assert spring.dp_rs_apply_bar == pytest.approx(1.5 * good.dp_rs_apply_bar)
    assert spring.dp_rs_release_bar == pytest.approx(1.5 * good.dp_rs_release_bar)


def test_structure_errors_of_inertias_shafts_and_elements(bench_params: BenchParams) -> None:
    spec = spec_of(bench_params)
    cases = [
        (replace(spec, inertia_kg_m2=spec.inertia_kg_m2[1:]),
         "^one inertia per shaft is needed$", "gearset"),
        (replace(spec, input_shaft="NOPE"), "^unknown shaft 'NOPE'$", "gearset"),
        (replace(spec, output_shaft=spec.input_shaft),
         "^input and output must be different shafts$", "gearset"),
    ]  # fmt: skip
    el = spec.elements[0]
    bad_el = replace(el, shafts=("NOPE",) * len(el.shafts))
    cases.append(
        (replace(spec, elements=(bad_el, *spec.elements[1:])),
         rf"^a {el.kind} needs {len(el.shafts)} known shaft\(s\), got \['NOPE'",
         f"gearset.elements.{el.name}")
    )  # fmt: skip
    for bad, message, field in cases:
        with pytest.raises(GearTrainError, match=message) as e:
            GearTrain(bad)
        assert e.value.field == field


def test_gear_errors_name_the_gear(bench_params: BenchParams) -> None:
    spec = spec_of(bench_params)
    gears = dict(spec.gears)
    for els, message in (
        (("K81", "X1", "X2"), "^gear 3: unknown element[(]s[)] X1, X2$"),
        (("B05", "B06"), r"^gear 3 \(B05 \+ B06\) is under-determined: it leaves 2 degrees"),
    ):
        broken = replace(spec, gears=tuple({**gears, "3": els}.items()))
        with pytest.raises(GearTrainError, match=message) as e:
            GearTrain(broken)
        assert e.value.field == "gearset.gears.3"


def test_reduced_inertia_adds_the_dyno_rotors(bench_params: BenchParams) -> None:
    """``M = G^T (J + J_in e_in e_in^T + J_out e_out e_out^T) G``, built here by hand."""
    from bench_server.plant.bench import Matrices

    tr = bench_params.train
    j = np.diag([float(v) for v in tr.spec.inertia_kg_m2])
    j[tr.i_in, tr.i_in] += bench_params.input_dyno.inertia_kg_m2
    j[tr.i_out, tr.i_out] += bench_params.output_dyno.inertia_kg_m2
    np.testing.assert_allclose(Matrices(bench_params).m, tr.G.T @ j @ tr.G, rtol=1e-12)
    np.testing.assert_allclose(tr.reduced_inertia(), tr.G.T @ tr.J @ tr.G, rtol=1e-12)
    assert bench_params.input_dyno.inertia_kg_m2 > 0.0
    assert tr.J[tr.i_in, tr.i_in] > 0.0  # the rotor adds to the shaft's own inertia


def test_a_clutch_cannot_join_a_shaft_to_itself(bench_params: BenchParams) -> None:
    spec = spec_of(bench_params)
    k, el = next((k, e) for k, e in enumerate(spec.elements) if e.kind == "clutch")
    looped = replace(el, shafts=(el.shafts[0], el.shafts[0]))
    elements = (*spec.elements[:k], looped, *spec.elements[k + 1 :])
    with pytest.raises(GearTrainError, match=f"^joins shaft {el.shafts[0]} to itself$") as e:
        GearTrain(replace(spec, elements=elements))
    assert e.value.field == f"gearset.elements.{el.name}"


def test_actuator_reset_defaults() -> None:
    from bench_server.plant.hydraulics import ActuatorState, ClutchActuator

    act = ClutchActuator(ActuatorParams())
    act.step(900.0, 1e-4)
    act.reset(ActuatorState.S4)  # the default s is 0: the plunger back
    assert (act.state, act.s, act.p_set_bar, act.last_transition) == ("S4", 0.0, 0.0, None)


def test_plant_value_errors_are_bench_errors_and_value_errors() -> None:
    from bench_server.core.errors import BenchError, BenchValueError

    assert issubclass(GearTrainError, BenchValueError)
    with pytest.raises(BenchValueError, match="strictly increasing") as e:
        LookupTable((1.0, 0.0), (0.0, 1.0))
    assert isinstance(e.value, BenchError)
    assert isinstance(e.value, ValueError)
