"""The bench plant: reference and compiled kernel agree; physics checks over shifts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bench_server.plant.bench import BenchParams, Matrices
from bench_server.plant.gains import coupled_poles
from bench_server.plant.kernel import BatchBench, FastBench, ReferenceBench
from bench_server.plant.ports import PlantInputs

ON_MA = 562.5  # 9 bar


def command(params: BenchParams, elements: tuple[str, ...]) -> tuple[float, ...]:
    return tuple(ON_MA if n in elements else 0.0 for n in params.train.element_names)


def shift_schedule(params: BenchParams, n_cycles: int, t_swap_cycle: int) -> list[PlantInputs]:
    """3 -> 4 single-swap upshift: K27 on at t_swap, K81 off 150 ms later."""
    g3 = params.train.gears["3"].elements
    g4 = params.train.gears["4"].elements
    out = []
    for c in range(n_cycles):
        if c < t_swap_cycle:
            els = g3
        elif c < t_swap_cycle + 150:
            els = tuple(sorted(set(g3) | set(g4)))
        else:
            els = g4
        out.append(PlantInputs(command(params, els), True, True, 60.0, 100.0))
    return out


@pytest.mark.slow_uncompiled
def test_reference_and_kernel_agree_over_a_shift(bench_params: BenchParams) -> None:
    ref, fast = ReferenceBench(bench_params), FastBench(bench_params)
    ref.reset("3", 100.0)
    fast.reset("3", 100.0)
    worst = 0.0
    for inp in shift_schedule(bench_params, 700, 20):
        a, b = ref.step(inp), fast.step(inp)
        for x, y in [
            (a.w_in_rad_s, b.w_in_rad_s),
            (a.t_out_nm, b.t_out_nm),
            *zip(a.pressures_bar, b.pressures_bar, strict=True),
            *zip(a.element_torque_nm, b.element_torque_nm, strict=True),
        ]:
            worst = max(worst, abs(x - y) / max(abs(x), 1e-3))
        assert a.actuator_states == b.actuator_states
    assert worst <= 1e-9
    # the shift happened: input speed moved from the 3rd- to the 4th-gear ratio
    r4 = float(bench_params.train.gears["4"].ratio)
    assert a.w_in_rad_s / a.w_out_rad_s == pytest.approx(r4, rel=2e-3)


def test_batch_equals_single_benches(bench_params: BenchParams) -> None:
    n, nc = 3, 200
    batch = BatchBench(bench_params, n)
    batch.reset("3", 100.0)
    cmd = np.zeros((n, nc, 6))
    g3 = bench_params.train.gears["3"].elements
    for k, name in enumerate(batch.element_names):
        if name in g3:
            cmd[:, :, k] = ON_MA
    torque = np.array([[20.0], [60.0], [-40.0]]) * np.ones((n, nc))
    ones = np.ones((n, nc), dtype=bool)
    rec = batch.run(cmd, ones, ones, torque, np.full((n, nc), 100.0))
    assert rec is not None
    for b in range(n):
        single = BatchBench(bench_params, 1)
        single.reset("3", 100.0)
        r1 = single.run(
            cmd[b : b + 1], ones[:1], ones[:1], torque[b : b + 1], np.full((1, nc), 100.0)
        )
        assert r1 is not None
        np.testing.assert_array_equal(r1[0], rec[b])
    assert rec[0, -1, 4] != rec[1, -1, 4]  # the benches really differ


@pytest.mark.slow_uncompiled
def test_energy_balance_over_a_shift(bench_params: BenchParams) -> None:
    """Input power + output-machine power - friction losses = dE_kin/dt, within 1 %."""
    p = replace(bench_params, cycle_s=bench_params.h_s)  # record every substep
    sim = BatchBench(p, 1)
    sim.reset("3", 100.0)
    g3, g4 = p.train.gears["3"].elements, p.train.gears["4"].elements
    both = tuple(sorted(set(g3) | set(g4)))
    n = 8000  # 0.8 s: K27 applied at 50 ms, K81 released at 200 ms
    cmd = np.empty((1, n, 6))
    cmd[0, :500] = command(p, g3)
    cmd[0, 500:2000] = command(p, both)
    cmd[0, 2000:] = command(p, g4)
    ones = np.ones((1, n), dtype=bool)
    e0 = sim.outputs().kinetic_energy_j
    w0_in, w0_out = sim.state.q[0, 0], sim.state.q[0, 1]
    rec = sim.run(cmd, ones, ones, np.full((1, n), 60.0), np.full((1, n), 100.0))
    assert rec is not None
    r = rec[0]
    # powers of substep i use the speeds at its start: the record of substep i - 1
    w_in = np.concatenate([[w0_in], r[:-1, 0]])
    w_out = np.concatenate([[w0_out], r[:-1, 1]])
    work = float(np.sum(p.h_s * (r[:, 4] * w_in + r[:, 5] * w_out - r[:, 6])))
    de = sim.outputs().kinetic_energy_j - e0
    losses = float(np.sum(p.h_s * r[:, 6]))
    assert losses > 1.0  # the shift dissipated energy in the elements
    assert abs(de) > 10.0
    print(f"dE = {de:.4f} J, work - losses = {work:.4f} J, losses = {losses:.2f} J")
    assert work == pytest.approx(de, rel=0.01)


@pytest.mark.slow_uncompiled
@pytest.mark.parametrize("gear", ["1", "2", "3", "4", "5", "6", "7", "8", "9", "R"])
def test_no_slip_in_engaged_elements_in_steady_state(bench_params: BenchParams, gear: str) -> None:
    bench = FastBench(bench_params)
    bench.reset(gear, 100.0)
    els = bench_params.train.gears[gear].elements
    inp = PlantInputs(command(bench_params, els), True, True, 50.0, 100.0)
    for _ in range(2500):
        out = bench.step(inp)
    for name, slip in zip(bench.element_names, out.slip_rad_s, strict=True):
        if name in els:
            assert abs(slip) <= 1e-6, (name, slip)
    assert out.w_in_rad_s / out.w_out_rad_s == pytest.approx(
        float(bench_params.train.gears[gear].ratio), rel=1e-7
    )


@pytest.mark.parametrize("gear", ["1", "2", "3", "4", "5", "6", "7", "8", "9", "R"])
def test_no_oscillation_of_engaged_elements(bench_params: BenchParams, gear: str) -> None:
    mx = Matrices(bench_params)
    tr = bench_params.train
    idx = [tr.element_names.index(e) for e in tr.gears[gear].elements]
    mask = sum(1 << k for k in idx)
    k_s = mx.k_table[mask][np.ix_(idx, idx)]
    poles = coupled_poles(tr, mx.m, idx, k_s, bench_params.friction.ti_s)
    assert len(poles) == 2 * len(idx)
    assert np.all(poles.real < 0.0)
    assert np.allclose(poles.imag, 0.0, atol=1e-6 * np.abs(poles).max())
    assert np.all(bench_params.h_s * np.abs(poles) < 1.0)


def test_no_pressure_without_pump(bench_params: BenchParams) -> None:
    bench = FastBench(bench_params)
    bench.reset("3", 100.0)
    els = bench_params.train.gears["3"].elements
    for _ in range(500):
        out = bench.step(PlantInputs(command(bench_params, els), False, True, 0.0, 100.0))
    assert max(out.pressures_bar) < 1e-3
    assert set(out.actuator_states) == {"S1"}


def test_wrong_number_of_commands_is_refused(bench_params: BenchParams) -> None:
    with pytest.raises(ValueError, match="valve commands"):
        FastBench(bench_params).step(PlantInputs((0.0,) * 5))
    with pytest.raises(ValueError, match="valve commands"):
        ReferenceBench(bench_params).step(PlantInputs((0.0,) * 7))


def test_capacity_is_eq6_of_the_contact_force(bench_params: BenchParams) -> None:
    from bench_server.plant.friction import clutch_capacity_nm

    for e in bench_params.elements:
        f_n = e.f_drag_n + e.piston_area_m2 * (12.0 - e.actuator.p_rs_apply_bar) * 1e5
        expected = clutch_capacity_nm(e.n_surfaces, e.r_inner_m, e.r_outer_m, e.mu_static, f_n)
        assert e.capacity_nm(12.0) == pytest.approx(expected, rel=1e-12)
        # below the apply plateau the plunger does not press the discs: drag only
        drag = e.geometry_m * e.mu_static * e.f_drag_n
        assert e.capacity_nm(e.actuator.p_rs_apply_bar) == pytest.approx(drag)
    # the heavily loaded elements hold their largest share of 100 N*m with margin at 12 bar
    shares = {"B06": 3.852, "K38": 3.130, "B08": 3.130}
    for e in bench_params.elements:
        if e.name in shares:
            assert e.capacity_nm(12.0) > 2.0 * shares[e.name] * 100.0


def test_compiled_and_uncompiled_runs_are_bit_identical(bench_params: BenchParams) -> None:
    """The reference executes the kernel's own functions uncompiled: same bits, every array."""
    ref, fast = ReferenceBench(bench_params), FastBench(bench_params)
    ref.reset("3", 100.0)
    fast.reset("3", 100.0)
    names = bench_params.train.element_names
    k27, k81 = names.index("K27"), names.index("K81")
    seen: set[tuple[str, str]] = set()
    for inp in shift_schedule(bench_params, 700, 20):  # the whole 3 -> 4 shift, 0.7 s
        out = ref.step(inp)
        assert out == fast.step(inp)
        seen.add((out.actuator_states[k27], out.actuator_states[k81]))
    for name, a, b in zip(fast.state._fields, ref.state, fast.state, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    # every phase was run: K27 filled its gap and applied (S2 -> S3), K81 released (S4 -> S1)
    assert {s for s, _ in seen} >= {"S1", "S2", "S3"}
    assert {s for _, s in seen} >= {"S3", "S4", "S1"}
    assert out.actuator_states[k27] == "S3"
    assert out.actuator_states[k81] == "S1"


_JIT_OFF_RUN = """
import json, sys
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs
p = load_bench_params(load_config())
f = FastBench(p)
f.reset("3", 100.0, 12.0)
cmd = (500.0, 0.0, 400.0, 300.0, 0.0, 200.0)
for _ in range(30):
    out = f.step(PlantInputs(cmd, True, True, 50.0, 100.0))
print(json.dumps([out.w_in_rad_s, out.w_out_rad_s, *out.pressures_bar, *out.element_torque_nm]))
"""


def test_the_plant_runs_with_numbas_jit_off_and_gives_the_same_figures() -> None:
    """The vcan guest and ``make mutation`` run with NUMBA_DISABLE_JIT=1: the same source."""
    import json
    import os
    import subprocess
    import sys

    off = subprocess.run(
        [sys.executable, "-c", _JIT_OFF_RUN], capture_output=True, text=True, check=False,
        env={**os.environ, "NUMBA_DISABLE_JIT": "1"}, timeout=300,
    )  # fmt: skip
    assert off.returncode == 0, off.stderr
    on = subprocess.run(
        [sys.executable, "-c", _JIT_OFF_RUN], capture_output=True, text=True, check=True,
        env={k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}, timeout=300,
    )  # fmt: skip
    assert json.loads(off.stdout) == json.loads(on.stdout)  # bit for bit
