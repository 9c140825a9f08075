"""The ``[park_lock]`` section: defaults, refused values naming file and field, stability."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.core.errors import ConfigError
from tests.helpers.configs import PAPER

if TYPE_CHECKING:
    from pathlib import Path


def refused(tmp_path: Path, text: str) -> ConfigError:
    path = tmp_path / "bench.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.source == str(path)
    return info.value


def test_park_lock_is_on_by_default_off_on_the_paper_bench_and_reaches_the_plant(
    tmp_path: Path,
) -> None:
    assert load_config().park_lock.enabled
    assert not load_config(PAPER).park_lock.enabled
    path = tmp_path / "bench.toml"
    path.write_text("[park_lock]\nenabled = true\nteeth = 11\n", encoding="utf-8")
    park = load_bench_params(load_config(path), path).park
    assert park.enabled
    assert park.teeth == 11
    assert park.ratchet_speed_rad_s == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("teeth = 1", "park_lock.teeth", "greater than or equal"),
        ("drop_time_s = 0.0", "park_lock.drop_time_s", "greater than"),
        ("gap_angle_rad = 0.7", "park_lock.gap_angle_rad", "below the pitch"),
        ("teeth = 30\nbacklash_rad = 0.25", "park_lock.backlash_rad", "below the pitch"),
        ("release_force_n = 40.0", "park_lock.release_force_n", "against the spring"),
        ("stiffness_nm_rad = 3e7", "park_lock.stiffness_nm_rad", "omega_n*h = 0.548"),
        ("damping_nm_s_rad = 6000.0", "park_lock.damping_nm_s_rad", "c*h/J = 0.6"),
        ("hold_nm = 1.0", "park_lock.hold_nm", "Extra inputs"),
    ],
)
def test_bad_park_values_name_file_field_and_reason(
    tmp_path: Path, text: str, field: str, words: str
) -> None:
    err = refused(tmp_path, f"[park_lock]\n{text}\n")
    assert err.field == field
    assert words in err.reason


def test_stability_uses_the_output_inertia(tmp_path: Path) -> None:
    err = refused(tmp_path, "[dynos.output]\ninertia_kg_m2 = 0.003\n[park_lock]\nenabled = true\n")
    assert err.field == "park_lock.stiffness_nm_rad"
    assert "omega_n*h <= 0.5" in err.reason
