"""Throughput of ``bench-server sweep`` and its scaling with workers.

The grid is the issue's goal: ``variants`` variants of the overlap-shift procedure, 3 s
simulated each (default 1000: tau = 150 .. 399 ms in 1 ms steps x input torque 30, 50, 70,
90 N*m), run once per worker count on local processes (or ``--dask``).  Each run reports wall
time (pool start to last result), variants/s and the real-time factor; ``scaling`` is the
speed-up of each worker count over the first.  ``goal_met``: the largest worker count's run
took <= ``goal_s`` (30 s for 1000 variants on 2 cores).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from bench_server.plant.kernel import BatchBench
from bench_server.plant.ports import PlantInputs
from bench_server.sweep.batch import Shift
from bench_server.sweep.run import Plan, run_sweep

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

TORQUES = (30.0, 50.0, 70.0, 90.0)


def grid(variants: int) -> list[dict[str, float]]:
    """``variants`` (tau, torque) pairs: tau in 1 ms steps from 150, four torques each."""
    out = []
    for i in range(variants):
        out.append(
            {"tau_ms": 150.0 + i // len(TORQUES), "input_torque_nm": TORQUES[i % len(TORQUES)]}
        )
    return out


def run(
    cfg: BenchConfig,
    params: BenchParams,
    variants: int = 1000,
    workers: tuple[int, ...] = (1, 2),
    dask: str | None = None,
    goal_s: float = 30.0,
) -> dict[str, Any]:
    """Run the grid once per worker count; return the JSON result."""
    BatchBench(params, 1).step_all([PlantInputs((0.0,) * len(params.elements))])  # warm
    vs = grid(variants)
    runs = []
    sim = 0.0
    for w in workers:
        rows, info = run_sweep(cfg, params, Shift(), vs, Plan(workers=w, dask=dask))
        sim = info["simulated_s"] / max(1, len(rows))
        runs.append({
            **{k: info[k] for k in ("workers", "backend", "chunks", "chunk_size", "wall_s",
                                    "variants_per_s", "real_time_factor")},
            "passed": sum(r["verdict"] == "pass" for r in rows),
            "errors": sum(1 for r in rows if r["error"]),
        })  # fmt: skip
    base = runs[0]["wall_s"]
    for r in runs:
        r["scaling"] = base / r["wall_s"] if r["wall_s"] > 0 else None
    last = runs[-1]
    return {
        "variants": variants,
        "simulated_s_per_variant": sim,
        "cpu_count": os.cpu_count(),
        "goal_s": goal_s,
        "goal_met": last["wall_s"] <= goal_s * variants / 1000,
        "runs": runs,
    }
