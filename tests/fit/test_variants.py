"""VariantBench: each bench with its own parameters, bit for bit its own BatchBench."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.core.errors import BenchValueError
from bench_server.plant.kernel import BatchBench
from bench_server.plant.models.bench import Schedule
from bench_server.plant.variants import VariantBench, signal_names, signals

CYCLES = 400


def schedule(n: int, ne: int, k27: int) -> tuple[np.ndarray, ...]:
    cmd = np.zeros((n, CYCLES, ne))
    cmd[:, 50:, k27] = 400.0  # K27 filled from cycle 50: fill, plateau, build-up
    ones = np.ones((n, CYCLES), dtype=np.bool_)
    return (
        cmd,
        ones,
        ones.copy(),
        np.full((n, CYCLES), 30.0),
        np.full((n, CYCLES), 80.0),
        np.zeros((n, CYCLES), dtype=np.bool_),
    )


def test_each_bench_is_bit_for_bit_its_own_batch_bench() -> None:
    base = load_bench_params(load_config(None))
    other = replace(
        base,
        input_dyno=replace(base.input_dyno, inertia_kg_m2=0.11),
        elements=tuple(replace(e, mu_static=0.14) for e in base.elements),
    )
    k27 = base.train.element_names.index("K27")
    vb = VariantBench([base, other, base])
    for b in range(vb.n):
        vb.reset(b, "3", 90.0, 12.0)
    u = schedule(3, len(base.elements), k27)
    rec = vb.run(Schedule(*u))
    for b, p in enumerate((base, other, base)):
        own = BatchBench(p, 1)
        own.reset("3", 90.0, 12.0)
        ref = own.run(*(a[b : b + 1] for a in u[:5]), park=u[5][b : b + 1])
        assert ref is not None
        np.testing.assert_array_equal(rec[b], ref[0])
    assert not np.array_equal(rec[0], rec[1])  # the parameters did change the run
    np.testing.assert_array_equal(rec[0], rec[2])


def test_signals_are_the_plant_outputs_of_the_fast_bench() -> None:
    from bench_server.plant.kernel import FastBench
    from bench_server.plant.ports import PlantInputs

    p = load_bench_params(load_config(None))
    names = signal_names(p.train.element_names)
    fb = FastBench(p)
    fb.reset("3", 90.0, 12.0)
    vb = VariantBench([p])
    vb.reset(0, "3", 90.0, 12.0)
    u = schedule(1, len(p.elements), p.train.element_names.index("K27"))
    rec = vb.run(Schedule(*u))[0]
    got = signals(rec, p, names)
    for c in range(CYCLES):
        out = fb.step(PlantInputs(tuple(u[0][0, c]), True, True, 30.0, 80.0))
        want = [
            out.w_in_rad_s,
            out.w_out_rad_s,
            out.t_in_nm,
            out.t_out_nm,
            out.loss_power_w,
            *out.pressures_bar,
            *out.slip_rad_s,
            *out.element_torque_nm,
            out.oil_temperature_c,
            out.line_pressure_bar,
        ]
        np.testing.assert_array_equal(got[:, c], want)


def test_parameter_sets_of_another_structure_are_refused() -> None:
    p = load_bench_params(load_config(None))
    q = replace(p, h_s=5e-5)
    with pytest.raises(BenchValueError, match="parameter set 1 differs in structure"):
        VariantBench([p, q])
    with pytest.raises(BenchValueError, match="not a plant signal"):
        signals(np.zeros((1, 30)), p, ["pressures_bar.X99"])
