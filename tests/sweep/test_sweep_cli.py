"""``bench-server sweep`` end to end: files, progress, local processes, Dask (LocalCluster and
an existing scheduler on loopback) giving the same results, and bad input refused."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from typing import TYPE_CHECKING, Any

import pytest

from bench_server.benchmarks.common import free_port
from bench_server.sweep.report import read_csv

if TYPE_CHECKING:
    from pathlib import Path


def sweep(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bench_server", "sweep", *args],
        capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], str]:
    out = tmp_path_factory.mktemp("sweep")
    p = sweep("--param", "tau=200:300:100", "--param", "input_torque=40,60", "--out", str(out),
              "--workers", "2", "--json", "--progress", "--traces", "2")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return out, json.loads(p.stdout), p.stderr


def test_a_local_sweep_writes_results_figures_and_a_summary(
    local_run: tuple[Path, dict[str, Any], str],
) -> None:
    out, summary, stderr = local_run
    rows = read_csv(out / "results.csv")
    assert [(r["tau_ms"], r["input_torque_nm"]) for r in rows] == [
        ("200.0", "40.0"), ("200.0", "60.0"), ("300.0", "40.0"), ("300.0", "60.0"),
    ]  # fmt: skip
    assert all(r["status"] == "0" and r["error"] == "" for r in rows)
    assert rows[0]["sync_time_ms"] != rows[1]["sync_time_ms"]  # the torque matters
    assert summary["variants"] == 4
    assert summary["backend"] == "processes"
    assert summary["workers"] == 2
    assert summary["passed"] + summary["failed"] == 4
    assert summary["passed"] == sum(r["verdict"] == "pass" for r in rows)
    assert summary["simulated_s"] == 12.0
    assert summary["variants_per_s"] > 0
    assert json.loads((out / "summary.json").read_text())["variants"] == 4
    for png in ("sweep.png", "traces.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "variant" in stderr  # the progress bar
    assert "Traceback" not in stderr


def test_dask_local_cluster_gives_the_same_results(
    local_run: tuple[Path, dict[str, Any], str], tmp_path: Path
) -> None:
    out, _, _ = local_run
    p = sweep("--param", "tau=200:300:100", "--param", "input_torque=40,60", "--out", str(tmp_path),
              "--workers", "2", "--dask", "local", "--json", "--no-figures")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["backend"] == "dask local"
    assert (tmp_path / "results.csv").read_text() == (out / "results.csv").read_text()


def test_an_existing_dask_scheduler_on_loopback(
    local_run: tuple[Path, dict[str, Any], str], tmp_path: Path
) -> None:
    from distributed import LocalCluster

    out, _, _ = local_run
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
        scheduler_port=free_port(), dashboard_address=None, silence_logs=logging.ERROR,
    ) as cluster:  # fmt: skip
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        p = sweep("--param", "tau=200:300:100", "--param", "input_torque=40,60", "--out",
                  str(tmp_path), "--dask", address, "--json", "--no-figures")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["backend"] == f"dask {address}"
    assert (tmp_path / "results.csv").read_text() == (out / "results.csv").read_text()


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"  # nobody listens
    p = sweep("--param", "tau=250", "--out", str(tmp_path), "--dask", address, timeout=120)
    assert p.returncode == 1
    assert f"--dask {address}: cannot connect" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (
            ["--param", "tau=400:100:10"],
            "command line: --param: tau=400:100:10: stop 100 is below start 400",
        ),
        (["--param", "sleep=1"], "unknown parameter 'sleep'"),
        (["--param", "tau=250.5"], "tau_ms must be whole numbers"),
        (["--param", "tau=0:1e308:1e-308"], "more than 1000000 values"),
        (["--param", "slow_fill.K99=2"], "unknown parameter 'slow_fill.K99'"),
        (["--param", "speed_sensor_dropout.K27=1"], "unknown parameter"),
        (["--param", "slow_fill.K27=0"], "0 outside [0.05, 10]"),
        (["--param", "sync_time_min_ms=800"], "sync_time_min_ms above sync_time_max_ms"),
        (["--shift", "3-6"], "--shift: 3-6 is not a single-swap shift"),
        (["--shift", "3-11"], "--shift: gear '11' has no gear byte"),
        (["--workers", "0"], "--workers: must be 1..256"),
        (["--workers", "1000"], "--workers: must be 1..256"),
        (["--dask", "foo"], "--dask: 'local' or a scheduler address"),
        (["--dask", "tcp://:"], "--dask: 'local' or a scheduler address"),
        (["--config", "/nonexistent/bench.toml"], "/nonexistent/bench.toml"),
    ],
)
def test_bad_input_exits_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], says: str
) -> None:
    from bench_server.cli import main

    assert main(["sweep", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert says in err
    assert not (tmp_path / "results.csv").exists()


def test_an_output_folder_that_cannot_take_the_results_is_refused_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from bench_server.cli import main

    (tmp_path / "results.csv").mkdir()
    assert main(["sweep", "--param", "tau=250", "--out", str(tmp_path)]) == 2
    assert "--out: cannot write into" in capsys.readouterr().err


def _flaky_chunk(cfg: Any, params: Any, shift: Any, job: Any, traces: Any) -> Any:
    from bench_server.sweep.batch import run_chunk

    if any(v.get("tau_ms") == 300.0 for _, v in job):
        raise RuntimeError("worker lost")
    return run_chunk(cfg, params, shift, job, traces)


def test_a_failing_chunk_keeps_the_other_chunks_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    from bench_server.config.loader import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.sweep import run as run_mod
    from bench_server.sweep.batch import Shift

    monkeypatch.setattr(run_mod, "run_chunk", _flaky_chunk)  # forked workers inherit it
    cfg = load_config(None)
    params = load_bench_params(cfg, None)
    vs = [{"tau_ms": t, "duration_s": 1.0} for t in (100.0, 200.0, 300.0, 400.0)]
    with pytest.raises(run_mod.SweepError, match="worker lost") as err:
        run_mod.run_sweep(cfg, params, Shift(), vs, run_mod.Plan(workers=2, chunk=1))
    kept = [r["tau_ms"] for r in err.value.rows]
    # the chunks done before the failure are kept (400 too if it had started: queued ones
    # are cancelled, running ones collected)
    assert kept[:2] == [100.0, 200.0]
    assert kept in ([100.0, 200.0], [100.0, 200.0, 400.0])
    assert all(r["error"] == "" for r in err.value.rows)


def test_a_failing_variant_keeps_its_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    from bench_server.config.loader import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.sweep.batch import Shift, run_chunk
    from bench_server.sweep.overlap import OverlapUpshift

    real = OverlapUpshift.after_cycle

    def diverge(self: OverlapUpshift, s: Any) -> None:
        if self.values["tau_ms"] == 200.0 and s.t_s > 0.5:
            raise FloatingPointError("plant state not finite")
        real(self, s)

    monkeypatch.setattr(OverlapUpshift, "after_cycle", diverge)
    cfg = load_config(None)
    rows = run_chunk(cfg, load_bench_params(cfg, None), Shift(),
                     [(i, {"tau_ms": t}) for i, t in enumerate((100.0, 200.0, 250.0))])  # fmt: skip
    assert rows[1]["error"] == "FloatingPointError: plant state not finite"
    assert rows[1]["verdict"] == "fail"
    assert [rows[0]["error"], rows[2]["error"]] == ["", ""]
    assert rows[0]["verdict"] == rows[2]["verdict"] == "pass"


def test_the_sweep_benchmark_compares_worker_counts() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "bench", "sweep", "--variants", "8",
         "--workers", "1,2", "--json"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["variants"] == 8
    assert [r["workers"] for r in res["runs"]] == [1, 2]
    for r in res["runs"]:
        assert r["errors"] == 0
        assert r["passed"] == 8  # tau 150-151 ms, 30-90 N*m: all inside the smoke limits
        assert r["wall_s"] > 0
    assert res["runs"][0]["scaling"] == 1.0
    assert isinstance(res["goal_met"], bool)


def test_ctrl_c_keeps_the_finished_variants(tmp_path: Path) -> None:
    import os
    import re
    import signal
    import time

    p = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "sweep", "--param", "tau=150:549:1",
         "--out", str(tmp_path), "--chunk", "4", "--workers", "2", "--progress",
         "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )  # fmt: skip
    assert p.stderr is not None

    def done(text: bytes) -> int:  # the progress bar's count of finished variants
        return max((int(m) for m in re.findall(rb"(\d+)/400", text)), default=0)

    seen = b""
    deadline = time.monotonic() + 120
    while done(seen) < 8 and time.monotonic() < deadline:  # two chunks or more are done
        chunk = p.stderr.read1(4096)  # type: ignore[attr-defined]
        if not chunk:
            break
        seen += chunk
    assert done(seen) >= 8, seen.decode(errors="replace")
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C reaches the whole foreground group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err.decode(errors="replace")
    assert b"interrupted after" in err
    assert b"Traceback" not in err
    rows = read_csv(tmp_path / "results.csv")
    assert 8 <= len(rows) < 400
    assert len(rows) % 4 == 0  # whole chunks only
    assert all(r["verdict"] in ("pass", "fail") and r["sync_time_ms"] for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["requested"] == 400
    assert summary["variants"] == len(rows)
