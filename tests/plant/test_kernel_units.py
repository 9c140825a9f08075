"""Kernel pieces: table lookup, parameter packing, records, resets, parameter changes."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.plant.kernel import BatchBench, FastBench, ReferenceBench
from bench_server.plant.lookup import LookupTable
from bench_server.plant.models.dyno import D_TINM, D_TOUTM
from bench_server.plant.models.lookup import interp, pad, tables
from bench_server.plant.models.shift_element import E_MUS
from bench_server.plant.ports import PlantInputs

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

ON_MA = 562.5


def gear_cmd(params: BenchParams, gear: str) -> tuple[float, ...]:
    on = params.train.gears[gear].elements
    return tuple(ON_MA if n in on else 0.0 for n in params.train.element_names)


TABLES = [
    LookupTable((0.0,), (0.3,)),
    LookupTable((0.0, 2.0), (0.14, 0.1)),
    LookupTable((-1.0, 0.0, 0.5, 4.0), (2.0, -1.0, 3.0, 3.5)),
]


@pytest.mark.parametrize("table", TABLES)
def test_kernel_lookup_equals_the_lookup_table(table: LookupTable) -> None:
    """The kernel's ``interp`` on padded tables, at the knots, between and beyond them."""
    stacked = tables([(t.x, t.y) for t in TABLES])
    k = TABLES.index(table)
    points = [table.x[0] - 1.0, *table.x, table.x[-1] + 1.0]
    points += [(a + b) / 2 for a, b in zip(table.x, table.x[1:], strict=False)]
    points += [a + 0.9 * (b - a) for a, b in zip(table.x, table.x[1:], strict=False)]
    for x in points:
        assert interp(stacked, k, x) == pytest.approx(table(x), rel=1e-15), x
    for x, y in zip(table.x, table.y, strict=True):  # at a knot: its value, not a rounded one
        assert interp(stacked, k, x) == y


def test_pad_holds_the_last_point() -> None:
    xs, ys, ns = pad([((0.0, 1.0, 2.0), (1.0, 2.0, 4.0)), ((5.0,), (7.0,))])
    assert ns.tolist() == [3, 1]
    assert xs.tolist() == [[0.0, 1.0, 2.0], [5.0, 5.0, 5.0]]
    assert ys.tolist() == [[1.0, 2.0, 4.0], [7.0, 7.0, 7.0]]


def test_every_output_of_the_kernel_equals_the_reference(bench_params: BenchParams) -> None:
    """Shaft speeds, slips, torques, losses and kinetic energy too, not only the speeds."""
    ref, fast = ReferenceBench(bench_params), FastBench(bench_params)
    ref.reset("3", 100.0)
    fast.reset("3", 100.0)
    for c in range(120):
        gear = "3" if c < 10 else "4"
        inp = PlantInputs(gear_cmd(bench_params, gear), True, True, 60.0, 100.0)
        a, b = ref.step(inp), fast.step(inp)
        assert a.actuator_states == b.actuator_states
        assert a.t_s == pytest.approx(b.t_s, rel=1e-12)
        for name in ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm", "loss_power_w",
                     "kinetic_energy_j"):  # fmt: skip
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-9, abs=1e-9), name
        for name in ("shaft_speeds_rad_s", "slip_rad_s", "element_torque_nm", "pressures_bar"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9)
    assert len(b.shaft_speeds_rad_s) == len(bench_params.train.G)
    assert b.loss_power_w > 0.0  # the shift dissipates in the slipping elements
    # kinetic energy is q M q / 2 of the reduced inertia (independent evaluation)
    q = fast.state.q[0]
    assert b.kinetic_energy_j == pytest.approx(0.5 * float(q @ fast.mx.m @ q), rel=1e-12)


def test_record_of_run_equals_the_outputs_cycle_by_cycle(bench_params: BenchParams) -> None:
    n = 40
    recorded, stepped = BatchBench(bench_params, 1), FastBench(bench_params)
    recorded.reset("3", 100.0)
    stepped.reset("3", 100.0)
    cmd = np.array([gear_cmd(bench_params, "3" if c < 5 else "4") for c in range(n)])[None]
    ones = np.ones((1, n), dtype=bool)
    rec = recorded.run(cmd, ones, ones, np.full((1, n), 60.0), np.full((1, n), 100.0))
    assert rec is not None
    ne = recorded.ne
    assert rec.shape == (1, n, 7 + 3 * ne + 4)
    for c in range(n):
        o = stepped.step(PlantInputs(tuple(cmd[0, c]), True, True, 60.0, 100.0))
        r = rec[0, c]
        assert (r[0], r[1]) == (o.w_in_rad_s, o.w_out_rad_s)
        assert r[6] == o.loss_power_w
        assert tuple(r[7 : 7 + ne]) == o.pressures_bar
        assert tuple(r[7 + ne : 7 + 2 * ne]) == o.slip_rad_s
        assert tuple(r[7 + 2 * ne : 7 + 3 * ne]) == o.element_torque_nm
        assert (r[7 + 3 * ne], r[8 + 3 * ne]) == (o.oil_temperature_c, o.line_pressure_bar)
        assert r[4] == stepped.state.dyno[0, D_TINM]
        assert (r[2], r[3]) == (stepped.state.qdot[0, 0], stepped.state.qdot[0, 1])
        assert r[5] == stepped.state.dyno[0, D_TOUTM]
    assert recorded.run(cmd, ones, ones, np.full((1, n), 60.0), np.zeros((1, n)), False) is None


def test_run_refuses_wrong_shapes(bench_params: BenchParams) -> None:
    b = BatchBench(bench_params, 2)
    ok = np.ones((2, 3), dtype=bool)
    with pytest.raises(ValueError, match=r"cmd must have shape \(n, cycles, 6\), got \(2, 3, 5\)"):
        b.run(np.zeros((2, 3, 5)), ok, ok, np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"enabled must have shape \(2, 3\), got \(2, 2\)"):
        b.run(np.zeros((2, 3, 6)), ok, ok[:, :2], np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"^pump must have shape \(2, 3\), got \(1, 3\)$"):
        b.run(np.zeros((2, 3, 6)), ok[:1], ok, np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"^torque_set_nm must have shape \(2, 3\)"):
        b.run(np.zeros((2, 3, 6)), ok, ok, np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"speed_set_rad_s must have shape \(2, 3\)"):
        b.run(np.zeros((2, 3, 6)), ok, ok, np.zeros((2, 3)), np.zeros((1, 3)))


def test_reset_of_one_bench_leaves_the_others(bench_params: BenchParams) -> None:
    b = BatchBench(bench_params, 3)
    b.reset("3", 100.0)
    before = [b.outputs(k) for k in range(3)]
    b.reset("3", bench=0)  # the default output speed is 0: the gear at rest
    assert b.outputs(0).w_out_rad_s == 0.0
    b.reset("3", 100.0, bench=0)
    b.reset(None, bench=1)
    assert b.outputs(0) == before[0]
    assert b.outputs(2) == before[2]
    rest = b.outputs(1)
    assert rest.w_in_rad_s == 0.0
    assert set(rest.actuator_states) == {"S1"}
    assert rest.pressures_bar == tuple(e.actuator.p_base_bar for e in bench_params.elements)
    b.reset("4", 50.0, pressure_bar=12.0, bench=2)
    g4 = b.outputs(2)
    assert g4.w_in_rad_s == pytest.approx(float(bench_params.train.gears["4"].ratio) * 50.0)
    on = bench_params.train.gears["4"].elements
    for name, st, p in zip(b.element_names, g4.actuator_states, g4.pressures_bar, strict=True):
        assert (st, p) == (("S3", 12.0) if name in on else ("S1", 0.2)), name
    assert (
        max(abs(s) for s, n in zip(g4.slip_rad_s, b.element_names, strict=True) if n in on) < 1e-9
    )


def test_set_params_changes_elements_only(bench_params: BenchParams) -> None:
    b = FastBench(bench_params)
    spec = bench_params.train.spec
    heavier = replace(spec, inertia_kg_m2=tuple(2 * j for j in spec.inertia_kg_m2))
    other_train = replace(bench_params, train=type(bench_params.train)(heavier))
    with pytest.raises(ValueError, match=r"^set_params cannot change the gear train$"):
        b.set_params(other_train)
    e0 = bench_params.elements[0]
    longer = replace(e0, mu_slip=LookupTable((0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0,
                                              9.0, 10.0, 11.0), (0.1,) * 12))  # fmt: skip
    bad = replace(bench_params, elements=(longer, *bench_params.elements[1:]))
    with pytest.raises(ValueError, match="set_params: table mu changed shape"):
        b.set_params(bad)
    weak = replace(e0, mu_static=e0.mu_static / 2)
    b.set_params(replace(bench_params, elements=(weak, *bench_params.elements[1:])))
    assert b.coeffs.element[0, E_MUS] == e0.mu_static / 2
    assert b.params.elements[0] is weak
