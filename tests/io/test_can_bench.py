"""The CAN benchmark runs and reports what it promises (numbers go to the README, not here)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_can_json() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "can", "--json",
         "--requests", "20", "--flood-s", "0.2"],
        capture_output=True, text=True, timeout=240, check=True,
    )  # fmt: skip
    res = json.loads(proc.stdout)
    for mode in ("virtual", "socketcand"):
        r = res[mode]
        assert r.get("error") is None
        assert r["uds_tester_present"]["n"] == 20
        assert r["uds_lost"] == 0
        assert r["tx_period_mean_ms"] is not None
        # the 10 ms frame really is cyclic: it keeps coming and none is lost or repeated
        # (its period is a benchmark figure, not asserted: a noisy host stretches it)
        assert r["tx_frames"] >= 20
        assert r["tx_alive_gaps"] == 0
        assert [f["rate_fps"] for f in r["flood"]] == [1000, 5000, 10000, 20000]
        assert all(f["handled"] + f["lost"] == f["sent"] for f in r["flood"])
        assert r["server_cycles"] > 0
