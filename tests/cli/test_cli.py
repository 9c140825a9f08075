"""The CLI: experiments' JSON and the paper's figures, figures on disk, error exits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench_server.cli import main


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def friction(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("fig")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench_server",
            "experiment",
            "friction",
            "--json",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout), out


def test_friction_json_keys(friction: tuple[dict, Path]) -> None:
    res, _ = friction
    keys = {"max_stick_speed_m_s", "breakaway_force_n", "slip_force_n", "stick_slip_period_s"}
    assert set(res["models"]) == {"kpki", "tanh", "event"}
    for model in res["models"].values():
        assert keys <= set(model)
    assert len(res["poles_per_s"]) == 2
    assert "k_pi_min" in res


def test_friction_reproduces_the_paper(friction: tuple[dict, Path]) -> None:
    res, _ = friction
    kpki, tanh = res["models"]["kpki"], res["models"]["tanh"]
    assert res["setup"]["duration_s"] >= 5.0
    assert kpki["max_stick_speed_m_s"] <= 6.7e-7
    assert tanh["max_stick_speed_m_s"] >= 1e-4
    assert kpki["breakaway_force_n"] == pytest.approx(0.25, abs=0.005)
    assert res["models"]["event"]["breakaway_force_n"] == pytest.approx(0.25, abs=0.005)
    assert kpki["slip_force_n"] == pytest.approx(0.2, abs=1e-6)
    assert kpki["cycles"] >= 5
    assert kpki["stick_slip_period_s"] > 0.0
    assert res["k_pi_min"] == pytest.approx(200.0)
    assert res["poles_per_s"] == pytest.approx([-550.51, -5449.49], abs=0.01)
    assert res["euler"]["stable"]
    assert res["euler"]["no_sign_flip"]


def test_friction_writes_png(friction: tuple[dict, Path]) -> None:
    res, out = friction
    assert res["figures"] == [str(out / "friction.png")]
    assert (out / "friction.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_friction_options_change_the_setup(capsys: pytest.CaptureFixture[str]) -> None:
    res = run_json(
        capsys, "experiment", "friction", "--json", "--duration", "2", "--velocity", "4e-3"
    )
    assert res["setup"]["duration_s"] == 2.0
    assert res["setup"]["drive_speed_m_s"] == 4e-3
    # the ramp tracking error doubles with the drive speed
    assert res["models"]["kpki"]["max_stick_speed_m_s"] == pytest.approx(1.333e-6, rel=0.01)


def test_friction_steps(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    res = run_json(capsys, "experiment", "friction-steps", "--json", "--out", str(tmp_path))
    peak = res["peak_step"]
    assert peak["below_v0_plus"]
    assert peak["stays_stick_mode"]
    assert peak["peak_speed_m_s"] == pytest.approx(3.85e-4, rel=0.02)
    assert res["near_peak_step"]["final_speed_m_s"] < 1e-9
    zero = res["zero_step"]
    assert zero["resticks"]
    assert 0.003 < zero["restick_time_s"] < 0.01
    assert not zero["spurious_rise"]
    assert zero["max_force_before_stop_n"] <= 0.2 + 1e-12
    assert zero["final_speed_m_s"] < 1e-9
    assert res["v0_plus_below_peak"]["breaks_away"]
    times = [row["restick_time_s"] for row in res["v0_minus_sweep"]]
    assert times == sorted(times)  # a smaller v0- re-sticks later
    assert (tmp_path / "friction_steps.png").is_file()


def test_actuator(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    res = run_json(capsys, "experiment", "actuator", "--json", "--out", str(tmp_path))
    sc = res["scenarios"]
    assert sc["I"]["states"] == ["S1", "S2", "S3", "S4", "S1"]
    assert sc["II"]["states"] == ["S4", "S2", "S3", "S4", "S1"]
    assert sc["III"]["states"] == ["S1", "S2", "S4", "S1"]
    assert sc["II"]["time_in_s2_s"] < sc["I"]["time_in_s2_s"]
    assert sc["III"]["time_in_s4_s"] < sc["I"]["time_in_s4_s"]
    assert res["checks"] == {"s2_shorter_in_II": True, "s4_shorter_in_III": True}
    setup = res["setup"]
    assert sc["I"]["time_in_s2_s"] == pytest.approx(setup["t_gap_s"], abs=1e-3)
    apply, release = sc["I"]["apply_plateau"], sc["I"]["release_plateau"]
    foot = setup["p_rs_apply_bar"] - setup["dp_rs_apply_bar"]
    assert foot < apply["level_bar"] < setup["p_rs_apply_bar"]
    assert release["level_bar"] < setup["p_rs_release_bar"]
    assert release["level_bar"] < apply["level_bar"]
    # the PT2 lags and the shifting blend bend the measured slope around the Moore slope
    assert apply["slope_bar_s"] == pytest.approx(setup["expected_apply_slope_bar_s"], rel=0.25)
    assert release["slope_bar_s"] == pytest.approx(setup["expected_release_slope_bar_s"], rel=0.25)
    assert sc["I"]["max_pressure_bar"] == pytest.approx(8.0, abs=0.05)
    assert (tmp_path / "actuator.png").is_file()


def test_bench_components_json(capsys: pytest.CaptureFixture[str]) -> None:
    res = run_json(capsys, "bench", "components", "--json", "--steps", "2000", "--repeat", "2")
    assert set(res["components"]) == {
        "actuator",
        "kpki_friction",
        "tanh_friction",
        "event_friction",
    }
    for comp in res["components"].values():
        assert comp["median_ns_per_step"] > 0.0


def run_cli(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-m", "bench_server", *argv],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        check=False,
    )


def test_bad_config_exits_2_with_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[friction]\nk_pi_n_s_m = 100\n", encoding="utf-8")
    proc = run_cli("check-config", str(cfg))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(cfg) in lines[0]
    assert "friction.k_pi_n_s_m" in lines[0]
    assert "200" in lines[0]


def test_bad_option_exits_2(tmp_path: Path) -> None:
    proc = run_cli("experiment", "friction", "--mass", "-0.1")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "option --mass: friction_benchmark.mass_kg" in proc.stderr


def test_check_config_ok() -> None:
    root = Path(__file__).resolve().parents[2]
    proc = run_cli("check-config", str(root / "configs" / "default.toml"))
    assert proc.returncode == 0
    assert proc.stdout.strip().endswith(": ok")


def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).with_name("bench-server")
    assert exe.is_file(), f"{exe} missing: install the project with `make test`"
    proc = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0
    assert proc.stdout.startswith("bench-server ")
