"""The S7 benchmark runs and reports what it promises (its figures go to docs/, not here)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_s7_json() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "s7", "--json",
         "--seconds", "2", "--clients", "3", "--rate-hz", "50"],
        capture_output=True, text=True, timeout=240, check=True,
    )  # fmt: skip
    r = json.loads(proc.stdout)
    assert r.get("error") is None
    for side in ("plain", "bench"):
        assert r[side]["client_errors"] == []
        assert r[side]["bad_responses"] == 0  # FF and 64 bytes in every answer
        assert r[side]["latency"]["n"] == 3 * 50 * 2  # every job of every client answered
    assert r["s7_counters"]["reads"] == r["bench"]["latency"]["n"]  # and counted by the bench
    assert r["s7_counters"]["refused"] == {}
    for phase in ("idle_before", "plain", "bench", "idle_after"):
        assert r[phase]["cycle"]["cycles"] > 0
        assert r[phase]["cycle"]["server_cpu_percent"] > 0.0
    assert r["ratio_p99"] == r["bench"]["latency"]["p99_ms"] / r["plain"]["latency"]["p99_ms"]
    assert set(r["cycle"]) == {"wake_p99_us", "overruns"}
    assert set(r["goals"]) == {"ratio_p99_le_1_5", "no_extra_overruns"}


def test_bench_s7_refuses_bad_arguments() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "s7", "--rate-hz", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--rate-hz: must be in (0, 1000]" in proc.stderr
    assert "Traceback" not in proc.stderr
