"""``bench-server bench fit --json``: the synthetic shift and plateau test, fitted and checked.

The recovery is a property of the fit at the documented seed, asserted; the wall time and
the rate are benchmark figures (docs/benchmarks.md), not asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_fit_recovers_six_parameters_and_the_shift() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "fit", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert set(r["parameters"]) == {
        "mu_K27_20",
        "mu_K27_100",
        "input_inertia",
        "pt2_time_constant",
        "gap_time",
        "return_spring_pressure",
    }
    for name, v in r["parameters"].items():
        assert {"true", "start", "fitted", "stderr"} <= set(v)
        assert 0.1 <= abs(v["true"] / v["start"] - 1.0) <= 0.3, name  # perturbed 10-30 %
        assert abs(v["fitted"] / v["true"] - 1.0) <= 0.03, (name, v)
        assert abs(v["fitted"] - v["true"]) <= 1.959963984540054 * v["stderr"], (name, v)
    assert r["max_rel_error"] <= 0.03
    assert r["all_in_ci95"]
    assert r["evaluations"] > 0
    assert r["wall_s"] > 0
    assert r["evaluations_per_s"] > 0
    assert 0 < r["rms_ratio"] < 1
    sync = r["sync_time_ms"]
    assert abs(sync["fitted"] - sync["true"]) <= 2.0, sync
    assert abs(sync["start"] - sync["true"]) > 2.0, sync  # the start values did not
