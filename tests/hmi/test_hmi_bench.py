"""The HMI benchmark runs and reports what it promises (its figures go to docs/, not here)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.hmi.test_browser import CHROMIUM


def test_bench_hmi_json() -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"Debian's chromium is not installed ({CHROMIUM}): `make test` as root does")
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "hmi", "--json", "--seconds", "2",
         "--browsers", "2", "--page", "overview"],
        capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = json.loads(proc.stdout)
    assert r.get("error") is None
    assert r["server_exit_code"] == 0
    for phase in ("without", "with_browsers", "with_stalled", "without_after"):
        assert r[phase]["cycles"] > 0
        assert r[phase]["wake_p99_us"] > 0.0
    assert r["ratio_p99"] == r["with_browsers"]["wake_p99_us"] / r["without"]["wake_p99_us"]
    assert len(r["messages_per_s"]) == len(r["bytes_per_s"]) == 2
    # every browser got messages, each a sample or a status (over 100 bytes each)
    for m, b in zip(r["messages_per_s"], r["bytes_per_s"], strict=True):
        assert m > 0.0
        assert b > 100.0 * m
    assert r["dropped"]["with_browsers"] == 0
    assert r["dropped"]["with_stalled"] > 0
    assert isinstance(r["cpu_percent_per_browser"], float)
    assert set(r["goals"]) == {"ratio_p99_le_1_2"}


@pytest.mark.parametrize(
    ("args", "error"),
    [
        (["--fifo", "0"], "--fifo: must be in 1..99"),
        (["--browsers", "0"], "--seconds/--browsers: must be positive"),
    ],
)
def test_bench_hmi_refuses_bad_arguments(args: list[str], error: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "hmi", *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert error in proc.stderr
    assert "Traceback" not in proc.stderr
