"""Timing log: bounded statistics (histograms) and file rotation."""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from bench_server.runtime.timing_log import (
    HEADER,
    RECORD,
    Rotation,
    TimingLog,
    read_log,
    read_logs,
    summary,
)
from bench_server.runtime.timing_stats import BIN_NS

if TYPE_CHECKING:
    from pathlib import Path

PERIOD = 1_000_000
TOL_US = BIN_NS / 2e3 + 1e-9


def random_fill(log: TimingLog, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lat = rng.gamma(2.0, 40_000.0, n).astype(np.int64) - 5_000  # a few negative
    lat[rng.integers(0, n, 5)] = 30_000_000  # beyond the bins
    exe = rng.lognormal(12.0, 0.5, n).astype(np.int64)
    jit = rng.normal(0.0, 20_000.0, n).astype(np.int64)
    for k in range(n):
        log.append(
            k, k * PERIOD, int(lat[k]), int(exe[k]), int(jit[k]),
            bool(exe[k] > 400_000), int(k % 997 == 0),
        )  # fmt: skip


def assert_close(approx: dict[str, Any], exact: dict[str, Any]) -> None:
    for key in ("cycles", "period_us", "duration_s", "overruns", "skipped"):
        assert approx[key] == exact[key], key
    assert approx["late_over_1_period"] == exact["late_over_1_period"]
    for group in ("latency", "jitter", "exec"):
        for q, v in exact[group].items():
            if v is None:
                assert approx[group][q] is None
            else:
                assert approx[group][q] == pytest.approx(v, abs=TOL_US), (group, q)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_histogram_summary_agrees_with_the_exact_one(seed: int) -> None:
    log = TimingLog(None, PERIOD, 0, 0, buffer_records=256, keep=True)
    random_fill(log, 5000, seed)
    log.close()
    exact = summary(log.header, log.records())
    assert_close(log.summary(), exact)
    assert log.summary()["latency"]["max_us"] == 30_000.0  # exact, beyond the bins


def test_summary_before_close_includes_the_partial_buffer() -> None:
    log = TimingLog(None, PERIOD, 0, 0, buffer_records=64, keep=True)
    random_fill(log, 100, 7)
    t_end = time.monotonic() + 10.0
    while log.summary()["cycles"] < 100 and time.monotonic() < t_end:
        time.sleep(0.01)  # the full buffer reaches the writer's statistics
    assert log.summary()["cycles"] == 100
    log.close()
    assert log.summary()["cycles"] == 100


def test_empty_and_single_record_summaries() -> None:
    log = TimingLog(None, PERIOD, 0, 0, keep=True)
    assert_close(log.summary(), summary(log.header, log.records()))
    log.append(0, 0, 10, 20, 5, False, 0)
    log.close()
    s = log.summary()
    assert s["cycles"] == 1
    assert s["jitter"]["p50_us"] is None  # the first record's jitter is left out, as exact
    assert_close(s, summary(log.header, log.records()))


def test_records_need_keep() -> None:
    log = TimingLog(None, PERIOD, 0, 0)
    log.close()
    with pytest.raises(RuntimeError, match="keep"):
        log.records()


def _rotated_run(tmp_path: Path, n: int, rotation: Rotation) -> tuple[TimingLog, Path]:
    path = tmp_path / "timing.bstl"
    log = TimingLog(path, PERIOD, 123, 456, buffer_records=100, keep=True, rotation=rotation)
    random_fill(log, n, 11)
    log.close()
    return log, path


def test_rotation_by_size_keeps_every_record_in_readable_files(tmp_path: Path) -> None:
    per_file = 300
    rot = Rotation(max_bytes=HEADER.size + per_file * RECORD.itemsize, keep=100)
    log, path = _rotated_run(tmp_path, 1000, rot)
    assert log.rotations == 3
    names = [p.name for p in sorted(tmp_path.glob("timing.bstl*"))]
    assert "timing.bstl.3.summary.json" in names
    sizes = [read_log(p)[1].size for p in (path.with_name(f"timing.bstl.{k}") for k in (3, 2, 1))]
    assert sizes == [per_file] * 3
    assert read_log(path)[1].size == 100
    for k in (1, 2, 3):
        assert path.with_name(f"timing.bstl.{k}").stat().st_size == rot.max_bytes
    header, recs = read_logs(path)
    assert (header.t0_ns, header.t0_unix_ns) == (123, 456)
    assert recs["index"].tolist() == list(range(1000))
    assert np.array_equal(recs, log.records())
    oldest = json.loads(path.with_name("timing.bstl.3.summary.json").read_text())
    assert (oldest["first_index"], oldest["last_index"]) == (0, per_file - 1)
    assert_close(oldest, summary(*read_log(path.with_name("timing.bstl.3"))))


def test_rotation_deletes_the_oldest_beyond_keep(tmp_path: Path) -> None:
    rot = Rotation(max_bytes=HEADER.size + 100 * RECORD.itemsize, keep=2)
    log, path = _rotated_run(tmp_path, 1050, rot)
    assert log.rotations == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "timing.bstl",
        "timing.bstl.1",
        "timing.bstl.1.summary.json",
        "timing.bstl.2",
        "timing.bstl.2.summary.json",
    ]
    _, recs = read_logs(path)
    assert recs["index"].tolist() == list(range(800, 1050))  # the newest, continuous
    assert (
        json.loads(path.with_name("timing.bstl.2.summary.json").read_text())["first_index"] == 800
    )


def test_rotation_by_time_and_keep_zero(tmp_path: Path) -> None:
    log, path = _rotated_run(tmp_path, 1000, Rotation(max_bytes=None, max_s=0.25, keep=0))
    assert log.rotations == 3
    assert [p.name for p in tmp_path.iterdir()] == ["timing.bstl"]
    assert read_log(path)[1]["index"].tolist() == list(range(750, 1000))
    log, path = _rotated_run(tmp_path, 1000, Rotation(max_bytes=None, max_s=0.3, keep=5))
    counts = [read_log(p)[1].size for p in sorted(tmp_path.glob("timing.bstl.[0-9]"))]
    assert counts == [300, 300, 300]
    assert read_logs(path)[1]["index"].tolist() == list(range(1000))


def test_a_new_log_deletes_the_rotated_files_of_an_earlier_run(tmp_path: Path) -> None:
    _rotated_run(tmp_path, 1000, Rotation(max_bytes=HEADER.size + 100 * RECORD.itemsize))
    assert (tmp_path / "timing.bstl.5").exists()
    log = TimingLog(tmp_path / "timing.bstl", PERIOD, 0, 0)
    log.close()
    assert [p.name for p in tmp_path.iterdir()] == ["timing.bstl"]


def test_read_logs_refuses_a_file_of_another_run(tmp_path: Path) -> None:
    _rotated_run(tmp_path, 300, Rotation(max_bytes=HEADER.size + 100 * RECORD.itemsize))
    (tmp_path / "other").mkdir()
    other = TimingLog(tmp_path / "other" / "timing.bstl", PERIOD, 999, 0)
    other.append(0, 0, 0, 0, 0, False, 0)
    other.close()
    (tmp_path / "other" / "timing.bstl").replace(tmp_path / "timing.bstl.1")
    with pytest.raises(ValueError, match="same run"):
        read_logs(tmp_path / "timing.bstl")


@pytest.mark.parametrize("kwargs", [{"max_bytes": 100}, {"max_s": 0.0}, {"keep": -1}])
def test_impossible_rotation_is_refused(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"max_bytes|max_s|keep"):
        Rotation(**kwargs)
