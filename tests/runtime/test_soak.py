"""Soak benchmark helpers: RSS of a process tree, the slope after the warm-up, CLI checks."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from bench_server.benchmarks.soak import descendants, rss_mb, slope_mb_per_min


def test_rss_and_descendants_of_a_process_tree() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert child.pid in descendants(os.getpid())
        assert rss_mb(child.pid) > 1.0
    finally:
        child.kill()
        child.wait()
    assert rss_mb(child.pid) == 0.0


def test_slope_ignores_the_warm_up() -> None:
    samples = [
        {"t_s": 5.0 * k, "total_mb": 100.0 + (50.0 if k < 12 else 0.5 * k)} for k in range(40)
    ]
    assert slope_mb_per_min(samples, 60.0) == pytest.approx(6.0)  # 0.5 MB per 5 s
    assert slope_mb_per_min(samples[:2], 60.0) is None


@pytest.mark.parametrize(
    "bad", [["--minutes", "0"], ["--log-max-bytes", "100"], ["--rate-hz", "0"]]
)
def test_bad_soak_options_are_refused(bad: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "soak", *bad],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
