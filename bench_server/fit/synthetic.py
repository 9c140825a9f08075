"""Synthetic recordings for a fit without a real bench: the bench itself, perturbed, measured.

:func:`make` draws the true values (each parameter's start times ``1 +- U(0.10, 0.30)``, the
sign drawn too and turned round where the bound would exclude it; ``numpy.random.default_rng
(seed)``), then records two runs with them, each as the bench's own ``plant.mf4``:

* ``shift/``: the overlap upshift 3->4 of ``bench-server sweep`` (the PLC, the TCU and its
  routine 0x0201 at tau = 250 ms, the plant), every cycle from t = 0 until the procedure ends;
* ``plateau/``: a fill test of the on-coming element K27 with the transmission at rest and
  the others open: K27 commanded to 3 bar, then to 6 bar, each for 1 s (fill, return-spring
  plateau, build-up), between 0 bar phases.

The plant's inputs are recorded exactly (they are the bench's own commands); the measured
outputs (speeds, torques, pressures) get Gaussian noise of ``noise`` times each channel's
range over the run, then are quantised to 1/4096 of that range (a 12-bit converter).
``spec.toml`` beside them fits them from the start values; ``truth.json`` holds the seed, the
true values and the noise-free shift's synchronisation time.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

from bench_server.config.schema import BenchConfig
from bench_server.config.station import station_parts
from bench_server.core.errors import BenchError
from bench_server.fit import SEED
from bench_server.fit.problem import build_base
from bench_server.fit.spec import FitSpec
from bench_server.io.recorder import (
    Recorder,
    input_channels,
    input_values,
    record_channels,
    record_values,
)
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs
from bench_server.station import Station
from bench_server.sweep.overlap import OverlapUpshift

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import NDArray

    from bench_server.fit.problem import Problem
    from bench_server.plant.bench import BenchParams

F64 = np.float64
#: the measured outputs (the rest of plant.mf4's default channels no bench measures)
MEASURED = ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm", "pressures_bar")
#: the six parameters of ``bench fit``: (name, path, lower, upper) around the defaults
PARAMETERS = (
    ("mu_K27_20", "friction_characteristic.elements.K27.mu[1]", 0.06, 0.24),
    ("mu_K27_100", "friction_characteristic.elements.K27.mu[2]", 0.065, 0.26),
    ("input_inertia", "dynos.input.inertia_kg_m2", 0.05, 0.3),
    ("pt2_time_constant", "transmission.actuator.post_gap_pt2.time_constant_s", 0.008, 0.04),
    ("gap_time", "transmission.actuator.t_gap_s", 0.15, 0.6),
    ("return_spring_pressure", "transmission.actuator.p_rs_apply_bar", 1.15, 2.5),
)
#: the plateau test: (seconds, K27 pressure command in bar)
PLATEAU = ((0.2, 0.0), (1.0, 3.0), (0.6, 0.0), (1.0, 6.0), (0.6, 0.0))
ON_COMING = "K27"
RATIO_TOLERANCE = 0.005  # the routine's: within 0.5 % of the to-gear's ratio


def true_values(problem: Problem, seed: int) -> NDArray[F64]:
    """Each start value perturbed by 10-30 %, the sign drawn (turned round at a bound)."""
    rng = np.random.default_rng(seed)
    mag = rng.uniform(0.10, 0.30, len(problem.start))
    sign = rng.choice([-1.0, 1.0], len(problem.start))
    x = problem.start * (1.0 + sign * mag)
    out = (x < problem.lower) | (x > problem.upper)
    return np.where(out, problem.start * (1.0 - sign * mag), x)


def _measured(rows: NDArray[F64], n_out: int, rng: np.random.Generator, noise: float) -> None:
    for k in range(n_out):
        v = rows[:, k]
        span = float(v.max() - v.min()) or 1.0
        v += rng.normal(0.0, noise * span, v.size)
        q = span / 4096.0
        rows[:, k] = np.round(v / q) * q


def _write(out: Path, channels: list[tuple[str, str]], t: NDArray[F64], rows: NDArray[F64]) -> None:
    rec = Recorder(out, channels, can_log=False)
    for ti, row in zip(t, rows, strict=True):
        rec.sample(float(ti), row.tolist())
    rec.close()
    if rec.error:
        raise BenchError(f"{out}: {rec.error}")


def shift_run(cfg: Any, params: BenchParams) -> tuple[NDArray[F64], NDArray[F64], dict[str, Any]]:
    """Run the 3->4 overlap upshift on a whole station; return ``(t, rows, its result)``."""
    plant = FastBench(params)
    s = Station(station_parts(cfg, params, plant))
    proc = OverlapUpshift.with_defaults({}, key_mask=cfg.uds.key_mask)
    proc.begin(s)
    t, rows = [], []
    k = 0
    while True:
        proc.before_cycle(s)
        s.cycle(k)
        proc.after_cycle(s)
        out = s.last
        assert out is not None
        t.append(out.t_s)
        rows.append(record_values(MEASURED, out) + input_values(s.inputs))
        k += 1
        if proc.done(s):
            break
    return np.array(t), np.array(rows), proc.result(s, 0)


def plateau_run(params: BenchParams) -> tuple[NDArray[F64], NDArray[F64]]:
    """Run the fill test of K27 at rest (see the module); return ``(t, rows)``."""
    plant = FastBench(params)
    plant.reset(None, 0.0)
    names = params.train.element_names
    valve = params.elements[0].actuator.valve
    t, rows = [], []
    for seconds, bar in PLATEAU:
        ma = float(np.interp(bar, valve.y, valve.x))
        cmd = tuple(ma if n == ON_COMING else 0.0 for n in names)
        u = PlantInputs(cmd, True, True, 0.0, 0.0)
        for _ in range(round(seconds / params.cycle_s)):
            out = plant.step(u)
            t.append(out.t_s)
            rows.append(record_values(MEASURED, out) + input_values(u))
    return np.array(t), np.array(rows)


def sync_time_ms(
    t: NDArray[F64], w_in: NDArray[F64], w_out: NDArray[F64], cmd_on: NDArray[F64], ratio: float
) -> float | None:
    """From the on-coming element's command until the ratio last enters +-0.5 % of ``ratio``.

    At 1 ms: the plant's own speeds every cycle (the routine's, in ``shift_run``'s result,
    reads the TCU's pulse-wheel speeds).
    """
    start = np.flatnonzero(cmd_on > 0.0)
    if start.size == 0:
        return None
    i0 = int(start[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = np.abs(w_in / w_out / ratio - 1.0) <= RATIO_TOLERANCE
    bad = np.flatnonzero(~ok[i0:])
    if bad.size == 0:
        return 0.0
    j = i0 + int(bad[-1]) + 1
    if j >= t.size:
        return None
    return float((t[j] - t[i0]) * 1000.0)


def spec_document() -> dict[str, Any]:
    """Return the spec that fits the two recordings from the start values."""
    residuals = ["w_in_rad_s", "t_in_nm", "t_out_nm", "pressures_bar.K27", "pressures_bar.K81"]
    return {
        "recordings": [
            {"name": "shift", "file": "shift/plant.mf4", "residuals": residuals},
            {
                "name": "plateau",
                "file": "plateau/plant.mf4",
                "start": {"output_speed_rad_s": 0.0},
                "residuals": ["pressures_bar.K27"],
            },
        ],
        "parameters": [
            {"name": n, "path": p, "lower": lo, "upper": hi} for n, p, lo, hi in PARAMETERS
        ],
        "solver": {
            "max_evaluations": 40,
            "stages": [{"parameters": [n for n, *_ in PARAMETERS[3:]], "recordings": ["plateau"]}],
        },
    }


def make(out: Path, seed: int = SEED, noise: float = 0.01) -> dict[str, Any]:
    """Write ``out/shift``, ``out/plateau``, ``out/spec.toml`` and ``out/truth.json``."""
    out.mkdir(parents=True, exist_ok=True)
    doc = spec_document()
    spec_path = out / "spec.toml"
    spec_path.write_text(
        f"# bench-server fit --synthetic: seed {seed}, noise {noise:g} of each range\n"
        + tomli_w.dumps(doc),
        encoding="utf-8",
    )
    problem = build_base(FitSpec.model_validate(doc), spec_path)
    x = true_values(problem, seed)
    params = problem.params(x)
    cfg = BenchConfig.model_validate(problem.documents(x)[0])
    rng = np.random.default_rng(seed + 1)
    els = params.train.element_names
    channels = record_channels(MEASURED, els, params.train.shaft_names) + input_channels(els)
    n_out = len(channels) - len(input_channels(els))
    t, rows, result = shift_run(cfg, params)
    clean = rows.copy()
    _measured(rows, n_out, rng, noise)
    _write(out / "shift", channels, t, rows)
    ratio = float(params.train.gears["4"].ratio)
    k27 = channels.index((f"valve_command_ma.{ON_COMING}", "mA"))
    sync = sync_time_ms(t, clean[:, 0], clean[:, 1], clean[:, k27] - clean[0, k27], ratio)
    tp, rows_p = plateau_run(params)
    _measured(rows_p, n_out, rng, noise)
    _write(out / "plateau", channels, tp, rows_p)
    truth = {
        "seed": seed,
        "noise": noise,
        "parameters": {n: float(v) for n, v in zip(problem.labels, x, strict=True)},
        "start": {n: float(v) for n, v in zip(problem.labels, problem.start, strict=True)},
        "sync_time_ms": sync,
        "routine_sync_time_ms": result["sync_time_ms"],
        "shift_s": float(t[-1]),
        "plateau_s": float(tp[-1]),
    }
    (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return truth
