"""Timing log: buffers, background writer, file format, reader, report."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.runtime.timing_log import HEADER, RECORD, TimingLog, read_log, summary

if TYPE_CHECKING:
    from pathlib import Path


def fill(log: TimingLog, n: int) -> None:
    for k in range(n):
        log.append(k, k * 1000, 10 + k % 7, 100 + k, (-1) ** k * 3, k % 50 == 0, k % 100 == 0)


def test_round_trip_over_many_buffers(tmp_path: Path) -> None:
    path = tmp_path / "t.bstl"
    log = TimingLog(path, 1000, 123, 456, buffer_records=16, buffers=2, keep=True)
    fill(log, 1000)
    log.close()
    log.close()  # idempotent
    header, recs = read_log(path)
    assert (header.period_ns, header.t0_ns, header.t0_unix_ns) == (1000, 123, 456)
    assert recs.size == 1000
    assert recs["index"].tolist() == list(range(1000))
    assert recs["exec_ns"][999] == 1099
    assert path.stat().st_size == HEADER.size + 1000 * RECORD.itemsize
    assert np.array_equal(log.records(), recs)


def test_torn_last_record_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "t.bstl"
    log = TimingLog(path, 1000, 0, 0)
    fill(log, 10)
    log.close()
    with path.open("ab") as f:
        f.write(b"\x01\x02\x03")
    assert read_log(path)[1].size == 10


@pytest.mark.parametrize("content", [b"", b"NOTALOG!" + bytes(56)])
def test_not_a_log_is_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "x.bstl"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="timing log"):
        read_log(path)


def test_summary_counts(tmp_path: Path) -> None:
    log = TimingLog(None, 1000, 0, 0, keep=True)
    fill(log, 200)
    log.close()
    s = summary(log.header, log.records())
    assert s["cycles"] == 200
    assert s["overruns"] == 4
    assert s["skipped"] == 2
    assert s["latency"]["max_us"] == pytest.approx(0.016)
    assert set(s["exec"]) == {"p50_us", "p90_us", "p99_us", "p999_us", "max_us"}


def test_timing_report_cli(tmp_path: Path) -> None:
    path = tmp_path / "t.bstl"
    log = TimingLog(path, 1000, 0, 0)
    fill(log, 300)
    log.close()
    png = tmp_path / "r.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench_server",
            "timing-report",
            str(path),
            "--json",
            "--png",
            str(png),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    res = json.loads(proc.stdout)
    assert res["cycles"] == 300
    assert res["figures"] == [str(png)]
    assert png.read_bytes()[:4] == b"\x89PNG"
    bad = subprocess.run(
        [sys.executable, "-m", "bench_server", "timing-report", str(tmp_path / "none.bstl")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
