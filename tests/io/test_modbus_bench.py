"""The Modbus benchmark runs and reports what it promises (numbers go to the README, not here)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_modbus_json() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "modbus", "--json",
         "--seconds", "2", "--clients", "3", "--rate-hz", "50"],
        capture_output=True, text=True, timeout=240, check=True,
    )  # fmt: skip
    r = json.loads(proc.stdout)
    assert r.get("error") is None
    assert r["client_errors"] == []
    assert r["bad_responses"] == 0  # every response matched its request, 50 registers each
    assert r["latency"]["n"] == 3 * 50 * 2  # every request of every client answered
    assert r["modbus_counters"]["reads"] == r["latency"]["n"]
    assert r["modbus_counters"]["exceptions"] == 0
    for phase in ("idle_before", "load", "idle_after"):
        assert r[phase]["cycles"] > 0
        assert r[phase]["exec_p99_us"] is not None
        assert r[phase]["server_cpu_percent"] > 0.0
    assert set(r["goal"]) == {"p99_le_2ms", "no_extra_overruns"}


def test_bench_modbus_refuses_bad_arguments() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "modbus", "--clients", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--seconds/--clients" in proc.stderr
    assert "Traceback" not in proc.stderr
