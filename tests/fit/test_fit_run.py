"""A fit end to end: recovered values, the fitted configuration, figures, workers, Ctrl-C."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from bench_server.cli import main
from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.fit import synthetic

ROOT = Path(__file__).resolve().parents[2]
ACTUATOR = [
    {"name": n, "path": p, "lower": lo, "upper": hi} for n, p, lo, hi in synthetic.PARAMETERS[3:]
]


def plateau_spec(folder: Path, data: Path, solver: dict[str, Any] | None = None) -> Path:
    doc = {
        "recordings": [
            {
                "name": "plateau",
                "file": str(data / "plateau" / "plant.mf4"),
                "start": {"output_speed_rad_s": 0.0},
                "residuals": ["pressures_bar.K27"],
            }
        ],
        "parameters": ACTUATOR,
        "solver": solver or {},
    }
    path = folder / "spec.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    return path


def fit_json(args: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["fit", *args, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_the_actuator_is_recovered_and_the_fitted_configuration_runs(
    synthetic_set: tuple[Path, dict[str, Any]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    data, truth = synthetic_set
    out = tmp_path / "out"
    r = fit_json([str(plateau_spec(tmp_path, data)), "--out", str(out)], capsys)
    assert not r["interrupted"]
    for name, v in r["parameters"].items():
        t = truth["parameters"][name]
        assert v["start"] == truth["start"][name] != t
        assert abs(v["fitted"] - t) <= 1.96 * v["stderr"], (name, v, t)
        assert v["identifiable"], v
        assert v["stderr"] >= v["stderr_statistical"] > 0
    assert r["rms_ratio"] < 0.5
    rms = r["rms"]["plateau"]["pressures_bar.K27"]
    assert rms["after"] < rms["before"]
    # the fitted configuration: what run --config reads, with the fitted values in it
    cfg_path = out / "fitted.toml"
    params = load_bench_params(load_config(cfg_path), cfg_path)
    act = params.elements[0].actuator
    fitted = {n: v["fitted"] for n, v in r["parameters"].items()}
    assert act.t_gap_s == fitted["gap_time"]
    assert act.p_rs_apply_bar == fitted["return_spring_pressure"]
    assert abs(1.0 / act.post_gap.omega_rad_s - fitted["pt2_time_constant"]) < 1e-15
    saved = json.loads((out / "fit.json").read_text())
    assert saved["parameters"] == json.loads(json.dumps(r["parameters"]))
    png = out / "overlay-plateau.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "check-config", str(cfg_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("where", [["--workers", "2"], ["--dask", "local", "--workers", "2"]])
def test_workers_and_dask_give_the_same_fit_as_one_process(
    where: list[str],
    synthetic_set: tuple[Path, dict[str, Any]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    data, _ = synthetic_set
    short = {"diff_steps": [0.01], "max_evaluations": 4}
    spec = str(plateau_spec(tmp_path, data, short))
    one = fit_json([spec], capsys)
    other = fit_json([spec, *where], capsys)
    for name, v in one["parameters"].items():
        assert other["parameters"][name]["fitted"] == v["fitted"]
        assert other["parameters"][name]["stderr"] == v["stderr"]
    assert other["evaluations"] == one["evaluations"] > 20


def test_cma_es_searches_after_the_fit(
    synthetic_set: tuple[Path, dict[str, Any]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    data, _ = synthetic_set
    spec = str(plateau_spec(tmp_path, data, {"diff_steps": [0.01], "max_evaluations": 4}))
    plain = fit_json([spec], capsys)
    spec = str(
        plateau_spec(
            tmp_path, data, {"diff_steps": [0.01], "max_evaluations": 4, "cma_evaluations": 40}
        )
    )
    r = fit_json([spec], capsys)
    assert "CMA-ES" in r["message"]
    assert r["evaluations"] >= plain["evaluations"] + 40
    assert r["cost_after"] <= plain["cost_after"]


def test_sigterm_ends_the_fit_with_its_best_candidate_written(
    synthetic_set: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    data, _ = synthetic_set
    spec = plateau_spec(tmp_path, data, {"max_evaluations": 1000})
    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "fit", str(spec), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    seen = bytearray()

    def read() -> None:
        assert p.stderr is not None
        while chunk := p.stderr.read1(256):  # type: ignore[attr-defined]
            seen.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 120

    def evaluations() -> int:
        counts = re.findall(rb"fit: (\d+) evaluations", bytes(seen))
        return int(counts[-1]) if counts else 0

    while evaluations() < 30:  # well into the fit, far from its end
        assert p.poll() is None, seen.decode()
        assert time.monotonic() < deadline, seen.decode()
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=120) == 130
    reader.join(timeout=10)
    r = json.loads((out / "fit.json").read_text())
    assert r["interrupted"]
    assert "interrupted" in r["message"]
    assert r["cost_after"] < r["cost_before"]
    assert r["evaluations"] < 1000
    load_bench_params(load_config(out / "fitted.toml"), out / "fitted.toml")


def test_a_parameter_the_data_cannot_see_is_flagged_and_relative_files_still_resolve(
    synthetic_set: tuple[Path, dict[str, Any]], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    data, _ = synthetic_set
    base = tmp_path / "base"
    base.mkdir()
    shutil.copy(ROOT / "configs" / "at_9speed.toml", base / "gearbox.toml")
    shutil.copy(ROOT / "configs" / "tcu_eol.dbc", base / "tcu.dbc")
    (base / "bench.toml").write_text(
        '[plant]\ntransmission_file = "gearbox.toml"\n[can.matrix]\ndbc_file = "tcu.dbc"\n'
    )
    spec = plateau_spec(tmp_path, data, {"diff_steps": [0.01], "max_evaluations": 3})
    doc = tomllib.loads(spec.read_text())
    doc["config"] = "base/bench.toml"
    # the output machine's gain, on a recording at rest with the output held at 0 rad/s
    doc["parameters"].append({"path": "dynos.output.kp_nm_s_rad", "lower": 30.0, "upper": 90.0})
    spec.write_text(tomli_w.dumps(doc))
    out = tmp_path / "out"
    r = fit_json([str(spec), "--out", str(out)], capsys)
    kp = r["parameters"]["dynos.output.kp_nm_s_rad"]
    assert not kp["identifiable"]
    assert kp["not_identifiable_because"], kp
    assert r["parameters"]["gap_time"]["identifiable"]
    fitted = tomllib.loads((out / "fitted.toml").read_text())
    assert fitted["plant"]["transmission_file"] == "transmission.toml"  # gearbox.toml, fitted
    assert fitted["can"]["matrix"]["dbc_file"] == str((base / "tcu.dbc").resolve())
    assert fitted["dynos"]["output"]["kp_nm_s_rad"] == kp["fitted"]
    params = load_bench_params(load_config(out / "fitted.toml"), out / "fitted.toml")
    assert params.output_dyno.kp_nm_s_rad == kp["fitted"]
