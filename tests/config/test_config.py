"""Configuration: defaults file, field descriptions, and clear refusals of bad input."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel

from bench_server.config.loader import load_config
from bench_server.config.schema import BenchConfig
from bench_server.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_TOML = ROOT / "configs" / "default.toml"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bench.toml"
    p.write_text(text, encoding="utf-8")
    return p


def refused(tmp_path: Path, text: str) -> ConfigError:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.source == str(path)
    assert "\n" not in info.value.line()
    return info.value


def test_shipped_default_file_equals_built_in_defaults() -> None:
    assert load_config(DEFAULT_TOML) == BenchConfig()
    assert load_config(None) == BenchConfig()


def _walk(model: type[BaseModel], prefix: str = ""):
    for name, info in model.model_fields.items():
        yield f"{prefix}{name}", info
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _walk(ann, f"{prefix}{name}.")


def test_every_field_has_a_description() -> None:
    missing = [name for name, info in _walk(BenchConfig) if not info.description]
    assert missing == []


def test_unknown_key_is_refused_with_its_path(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator]\nt_gap_ms = 300\n")
    assert err.field == "actuator.t_gap_ms"
    assert "Extra inputs" in err.reason


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[friction_benchmark]\nmass_kg = -0.1\n", "friction_benchmark.mass_kg"),
        ("[friction_benchmark]\nmass_kg = 0\n", "friction_benchmark.mass_kg"),
        ("[actuator]\nt_gap_s = 0.0\n", "actuator.t_gap_s"),
        ("[actuator]\nt_gap_s = -0.3\n", "actuator.t_gap_s"),
        ("[solver]\nstep_s = 0\n", "solver.step_s"),
        ("[friction]\nti_s = -1e-3\n", "friction.ti_s"),
        ('[friction_benchmark]\nmass_kg = "0.1"\n', "friction_benchmark.mass_kg"),
    ],
)
def test_impossible_single_values_are_refused(tmp_path: Path, text: str, field: str) -> None:
    err = refused(tmp_path, text)
    assert err.field == field


def test_v0_minus_not_below_v0_plus_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction]\nv0_plus_m_s = 1e-4\nv0_minus_m_s = 1e-4\n")
    assert err.field == "friction.v0_minus_m_s"
    assert "below v0_plus" in err.reason


def test_release_plateau_above_apply_plateau_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator]\np_rs_release_bar = 1.6\n")
    assert err.field == "actuator.p_rs_release_bar"
    assert "1.6" in err.reason


def test_base_pressure_above_apply_foot_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator]\np_base_bar = 1.4\n")
    assert err.field == "actuator.p_base_bar"


def test_valve_table_must_reach_apply_plateau(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator.valve]\ncurrent_ma = [0.0, 1000.0]\npressure_bar = [0, 1]\n")
    assert err.field == "actuator.valve.pressure_bar"


def test_valve_table_must_increase(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator.valve]\ncurrent_ma = [0.0, 0.0]\npressure_bar = [0, 16]\n")
    assert err.field == "actuator.valve"
    assert "strictly increasing" in err.reason


def test_k_pi_below_non_oscillation_bound_names_the_bound(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction]\nk_pi_n_s_m = 150\n")
    assert err.field == "friction.k_pi_n_s_m"
    assert "K_PI_min" in err.reason
    assert "200" in err.reason


def test_k_pi_bound_follows_the_configured_mass(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction_benchmark]\nmass_kg = 0.4\n")
    assert err.field == "friction.k_pi_n_s_m"
    assert "800" in err.reason


def test_k_pi_beyond_euler_sign_flip_limit_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction]\nk_pi_n_s_m = 1500\n")
    assert "sign-flip" in err.reason
    assert "1052.63" in err.reason


def test_tanh_v0_below_euler_bound_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction_benchmark]\ntanh_v0_m_s = 1e-4\n")
    assert err.field == "friction_benchmark.tanh_v0_m_s"
    assert "0.00025" in err.reason


def test_f_slip_above_f_stick_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[friction_benchmark]\nf_slip_n = 0.3\n")
    assert err.field == "friction_benchmark.f_slip_n"


def test_unstable_pt2_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator.pre_gap_pt2]\nomega_rad_s = 30000.0\ndamping = 0.9\n")
    assert err.field == "actuator.pre_gap_pt2.omega_rad_s"


def test_bad_toml_syntax_names_file_and_position(tmp_path: Path) -> None:
    err = refused(tmp_path, "[actuator\nt_gap_s = 0.3\n")
    assert "invalid TOML" in err.reason
    assert "line 1" in err.reason


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


def test_override_errors_name_the_option() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, {"friction_benchmark.mass_kg": (-1.0, "--mass")})
    assert info.value.source == "option --mass"
    assert info.value.field == "friction_benchmark.mass_kg"


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        (
            '[start]\ngear = "11"\n',
            "start.gear",
            "unknown gear '11'; gears: 1, 2, 3, 4, 5, 6, 7, 8, 9, R",
        ),
        ('[tcu]\nintermediate_shaft = "W99"\n', "tcu.intermediate_shaft", "unknown shaft 'W99'"),
    ],
)
def test_names_the_transmission_lacks_are_config_errors_in_check_config_and_run(
    tmp_path: Path, text: str, field: str, reason: str
) -> None:
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    for cmd in (["check-config", str(bad)], ["run", "--config", str(bad), "--duration", "0.1"]):
        p = subprocess.run(
            [sys.executable, "-m", "bench_server", *cmd],
            capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False,
        )  # fmt: skip
        assert p.returncode == 2, p.stderr
        assert "Traceback" not in p.stderr
        assert f"bench-server: {bad}: {field}: {reason}" in p.stderr  # the file it came from
