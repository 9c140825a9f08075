"""Timing benchmark: the cyclictest parser, and one short functional run."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from bench_server.benchmarks.timing import histogram_stats, parse_cyclictest

CANNED = """# /dev/cpu_dma_latency set to 0us
# Histogram
000010 000050
000020 000040
000030 000009
001500 000001
# Total: 000000100
# Min Latencies: 00010
# Avg Latencies: 00016
# Max Latencies: 01500
# Histogram Overflows: 00000
"""


def test_parse_cyclictest_histogram() -> None:
    st = parse_cyclictest(CANNED, 1000.0)
    assert st["cycles"] == 100
    assert st["p50_us"] == 10.0
    assert st["p99_us"] == 30.0
    assert st["p999_us"] == 1500.0
    assert st["max_us"] == 1500.0
    assert st["overruns"] == 1


def test_overflows_count_as_late() -> None:
    st = parse_cyclictest(CANNED.replace("Overflows: 00000", "Overflows: 00003"), 1000.0)
    assert st["cycles"] == 103
    assert st["overruns"] == 4


def test_caught_up_cycles_are_those_after_an_overrun_that_skipped_nothing() -> None:
    import numpy as np

    from bench_server.benchmarks.timing import caught_up_mask

    overrun = np.array([False, True, True, False, True, False, False])
    skipped = np.array([0, 0, 0, 0, 5, 0, 0])
    # 1 overran: 2 caught up; 2 overran: 3 caught up; 4 overran but skipped 5: 5 waited
    assert caught_up_mask(overrun, skipped).tolist() == [
        False, False, True, True, False, False, False,
    ]  # fmt: skip


def test_empty_histogram() -> None:
    assert histogram_stats({}, None, 1000.0)["p99_us"] is None


def test_short_run_against_cyclictest() -> None:
    if shutil.which("cyclictest") is None:
        pytest.skip("cyclictest (Debian rt-tests) not installed: `make test` installs it as root")
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "timing", "--seconds", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    res = json.loads(proc.stdout)
    assert res["exit_code"] == 0
    for side in ("server", "cyclictest"):
        assert {"p50_us", "p99_us", "p999_us", "max_us", "overruns", "cycles"} <= set(res[side])
    assert res["server"]["cycles"] == 2000
    assert res["cyclictest"]["cycles"] == 2000
    assert res["ratio_p99"] > 0.0
    assert res["ratio_p999"] > 0.0
    # like with like: the server's timer wake-ups (cyclictest skips missed periods, the
    # server catches them up; each caught-up cycle follows an overrun)
    srv, ct = res["server"], res["cyclictest"]
    assert 0 <= srv["caught_up"] <= srv["overruns"]
    assert srv["timer_wakes"]["p99_us"] <= srv["max_us"]
    assert res["ratio_p99"] == srv["timer_wakes"]["p99_us"] / max(ct["p99_us"], 1.0)
    assert res["ratio_p99_all_cycles"] == srv["p99_us"] / max(ct["p99_us"], 1.0)
    assert res["ratio_p999"] == srv["timer_wakes"]["p999_us"] / max(ct["p999_us"], 1.0)
    assert res["options"]["timer"]["effective"] is True
    assert res["server"]["telemetry_sent"] > 0
