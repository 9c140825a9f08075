"""``bench-server bench fit``: the calibration on synthetic recordings, against the truth.

:func:`bench_server.fit.synthetic.make` records the 3->4 overlap shift and K27's plateau test
with six perturbed parameters and 1 % noise (seed ``--seed``); ``fit`` fits them from the
start values.  Reported per parameter: the true, start and fitted values, the standard
error, the relative error and whether the truth lies in the 95 % interval; the fit's wall
time, its evaluations, the residual RMS ratio after/before; and the shift's synchronisation
time (from the command of the on-coming element until the ratio last enters +-0.5 % of 4th
gear's, at 1 ms) of the recording without noise, replayed with the start values and with
the written ``fitted.toml``.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from bench_server.fit import SEED

__all__ = ["run"]


def run(seed: int = SEED, workers: int = 2, out: str | None = None) -> dict[str, Any]:
    """Make, fit, compare; return the JSON result."""
    from bench_server.cli.fit import run_fit
    from bench_server.config.loader import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.fit import synthetic
    from bench_server.fit.problem import replay

    with tempfile.TemporaryDirectory(prefix="bench-fit-") as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        t0 = time.perf_counter()
        truth = synthetic.make(folder, seed)
        made_s = time.perf_counter() - t0
        result, problem = run_fit(folder / "spec.toml", folder / "result", workers, None, True)
        result.pop("_fit")
        fitted_cfg = folder / "result" / "fitted.toml"
        fitted = load_bench_params(load_config(fitted_cfg), fitted_cfg)
        shift = problem.data[[d.name for d in problem.data].index("shift")]
        # w_in and w_out of each, whatever the shift's residual signals are
        speeds = replace(shift, signals=("w_in_rad_s", "w_out_rad_s"))
        rows = [(problem.params(problem.start), speeds), (fitted, speeds)]
        ratio = float(fitted.train.gears["4"].ratio)
        k27 = fitted.train.element_names.index(synthetic.ON_COMING)
        sync = {}
        for name, sims in zip(("start", "fitted"), replay(rows), strict=True):
            sync[name] = synthetic.sync_time_ms(shift.t, sims[0], sims[1], shift.cmd[:, k27], ratio)
    params = {}
    for name, v in result["parameters"].items():
        t = truth["parameters"][name]
        params[name] = {
            "true": t,
            "start": v["start"],
            "fitted": v["fitted"],
            "stderr": v["stderr"],
            "stderr_statistical": v["stderr_statistical"],
            "resolution": v["resolution"],
            "rel_error": abs(v["fitted"] / t - 1.0),
            "in_ci95": bool(abs(v["fitted"] - t) <= 1.959963984540054 * v["stderr"]),
            "identifiable": v["identifiable"],
        }
    rel = [p["rel_error"] for p in params.values()]
    true_sync = truth["sync_time_ms"]
    return {
        "seed": seed,
        "noise": truth["noise"],
        "workers": workers,
        "recordings_s": {"shift": truth["shift_s"], "plateau": truth["plateau_s"]},
        "parameters": params,
        "max_rel_error": max(rel),
        "all_within_3_percent": all(r <= 0.03 for r in rel),
        "all_in_ci95": all(p["in_ci95"] for p in params.values()),
        "wall_s": result["wall_s"],
        "synthetic_s": made_s,
        "evaluations": result["evaluations"],
        "evaluations_per_s": result["evaluations_per_s"],
        "jacobians": result["jacobians"],
        "rms_ratio": result["rms_ratio"],
        "rms": result["rms"],
        "message": result["message"],
        "sync_time_ms": {"true": true_sync, **sync},
        "sync_time_error_ms": None
        if sync["fitted"] is None or true_sync is None
        else abs(sync["fitted"] - true_sync),
    }


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(run(), indent=2))
