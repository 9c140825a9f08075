"""UUT defects: each changes the right parameters, and the plant behaves as the defect says."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.plant.defects import KINDS, SENSOR_KINDS, Defect, apply
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

EL = "K81"


def test_each_defect_changes_only_its_element(bench_params: BenchParams) -> None:
    k = bench_params.train.element_names.index(EL)
    good = bench_params.elements[k]
    for kind in KINDS:
        if kind in SENSOR_KINDS:  # the sensors' defects leave the plant as it is
            assert apply(bench_params, [Defect(kind, "input")]) == bench_params
            continue
        if kind in ("dragging_clutch", "worn_pump", "weak_park_spring"):  # test_effects.py
            continue
        bad = apply(bench_params, [Defect(kind, EL)])
        others = [e for i, e in enumerate(bad.elements) if i != k]
        assert others == [e for i, e in enumerate(bench_params.elements) if i != k]
        e = bad.elements[k]
        f = KINDS[kind]
        assert f is not None
        if kind == "wrong_return_spring":
            assert e.actuator.p_rs_apply_bar == pytest.approx(good.actuator.p_rs_apply_bar * f)
            assert e.actuator.p_rs_release_bar == pytest.approx(good.actuator.p_rs_release_bar * f)
            assert e.actuator.t_gap_s == good.actuator.t_gap_s
        elif kind == "weak_clutch":
            assert e.mu_static == pytest.approx(good.mu_static * f)
            assert e.mu_slip.y == pytest.approx(tuple(v * f for v in good.mu_slip.y))
            assert e.actuator == good.actuator
        elif kind == "slow_fill":
            assert e.actuator == replace(good.actuator, t_gap_s=good.actuator.t_gap_s * f)
        elif kind == "leaking_actuator":
            assert e.actuator.valve.y == pytest.approx(tuple(v * f for v in good.actuator.valve.y))
            assert e.mu_static == good.mu_static


@pytest.mark.parametrize(
    ("defect", "reason"),
    [
        (Defect("worn_gears", EL), "unknown defect"),
        (Defect("weak_clutch", "X99"), "needs a shift element"),
        (Defect("weak_clutch", EL, 0.0), r"factor must be in \(0, 10\]"),
        (Defect("speed_sensor_dropout", "turbine"), "needs a sensor"),
        (Defect("speed_sensor_dropout", "input", 0.5), "takes no factor"),
        (Defect("sensor_wrong_teeth", EL), "needs a sensor"),
        (Defect("sensor_wrong_teeth", "input", 11.0), r"factor must be in \(0, 10\]"),
        (Defect("sensor_missing_tooth", "output", 1.5), "a tooth count >= 1"),
        (Defect("sensor_missing_tooth", "output", 0.0), "a tooth count >= 1"),
    ],
)
def test_bad_defects_are_refused(bench_params: BenchParams, defect: Defect, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        apply(bench_params, [defect])


def _ma(params: BenchParams, bar: float) -> float:
    v = params.elements[0].actuator.valve
    return float(np.interp(bar, v.y, v.x))


def _apply_trace(params: BenchParams, defects: list[Defect], p_set: float, s: float) -> list[float]:
    """Pressure of EL, 1 ms apart, after commanding ``p_set`` to it from rest."""
    plant = FastBench(params)
    plant.set_params(apply(params, defects))
    plant.reset(None, 0.0)
    k = params.train.element_names.index(EL)
    ma = [0.0] * len(params.elements)
    ma[k] = _ma(params, p_set)
    inp = PlantInputs(tuple(ma), True, False, 0.0, 0.0)
    return [plant.step(inp).pressures_bar[k] for _ in range(round(s / params.cycle_s))]


def test_wrong_return_spring_raises_the_apply_plateau(bench_params: BenchParams) -> None:
    t_gap = bench_params.elements[0].actuator.t_gap_s
    mid = round(t_gap / 2 / bench_params.cycle_s)  # half way through the stroke: on the plateau
    good = _apply_trace(bench_params, [], 8.0, t_gap)[mid]
    bad = _apply_trace(bench_params, [Defect("wrong_return_spring", EL)], 8.0, t_gap)[mid]
    assert bad / good == pytest.approx(1.2, rel=0.03)


@pytest.mark.slow_uncompiled
def test_slow_fill_doubles_the_time_to_pressure(bench_params: BenchParams) -> None:
    def t_reach(defects: list[Defect]) -> float:
        trace = _apply_trace(bench_params, defects, 8.0, 2.0)
        return (np.argmax(np.asarray(trace) > 7.0) + 1) * bench_params.cycle_s

    good, slow = t_reach([]), t_reach([Defect("slow_fill", EL)])
    t_gap = bench_params.elements[0].actuator.t_gap_s
    assert slow - good == pytest.approx(t_gap, rel=0.05)  # one more t_gap of stroke


@pytest.mark.slow_uncompiled
def test_leaking_actuator_never_reaches_p_set(bench_params: BenchParams) -> None:
    good = _apply_trace(bench_params, [], 8.0, 2.0)[-1]
    leak = _apply_trace(bench_params, [Defect("leaking_actuator", EL)], 8.0, 2.0)[-1]
    assert good == pytest.approx(8.0, abs=0.05)
    assert leak == pytest.approx(0.75 * 8.0, abs=0.05)


def _slip_torque(params: BenchParams, defects: list[Defect]) -> float:
    """Input torque at which EL starts to slip in 3rd gear at reduced pressure (a ramp)."""
    plant = FastBench(params)
    plant.set_params(apply(params, defects))
    names = params.train.element_names
    k = names.index(EL)
    engaged = params.train.gears["3"].elements
    assert EL in engaged
    p_hold = 3.0
    plant.reset("3", 50.0, p_hold)
    ma = tuple(_ma(params, p_hold) if n in engaged else 0.0 for n in names)
    for i in range(4000):  # 4 s, input torque ramped 0 -> 400 N*m
        out = plant.step(PlantInputs(ma, True, True, 0.1 * i, 50.0))
        if abs(out.slip_rad_s[k]) > 1.0:
            return 0.1 * i
    return float("inf")


def test_weak_clutch_slips_at_less_torque(bench_params: BenchParams) -> None:
    good = _slip_torque(bench_params, [])
    weak = _slip_torque(bench_params, [Defect("weak_clutch", EL)])
    assert good < float("inf")  # the ramp reaches the good element's capacity
    assert weak / good == pytest.approx(0.7, rel=0.1)


def test_set_params_keeps_the_state(bench_params: BenchParams) -> None:
    plant = FastBench(bench_params)
    plant.reset("3", 100.0, 12.0)
    ma = tuple(0.0 for _ in bench_params.elements)
    before = plant.step(PlantInputs(ma, True, True, 0.0, 100.0))
    plant.set_params(apply(bench_params, [Defect("weak_clutch", EL)]))
    after = plant.step(PlantInputs(ma, True, True, 0.0, 100.0))
    assert after.w_out_rad_s == pytest.approx(before.w_out_rad_s, rel=1e-3)
    assert after.t_s == pytest.approx(before.t_s + bench_params.cycle_s)
    plant.set_params(bench_params)  # and back to the good unit
    assert plant.params == bench_params
