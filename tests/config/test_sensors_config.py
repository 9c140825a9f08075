"""The ``[sensors]`` section: defaults, and bad values refused naming file, field and reason."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.config.sensors import sensing_params
from bench_server.core.errors import ConfigError
from tests.helpers.configs import PAPER

if TYPE_CHECKING:
    from pathlib import Path


def test_defaults_are_on_with_the_tcu_sensor_and_encoder_figures() -> None:
    cfg = load_config()
    assert cfg.sensors.enabled is True
    assert load_config(PAPER).sensors.enabled is False
    assert sensing_params(load_config(PAPER)) is None
    sp = sensing_params(cfg, force=True)
    assert sp is not None
    assert [s.teeth for s in sp.tcu] == [60, 60, 60]
    assert {(s.sample_period_s, s.average_samples, s.direction) for s in sp.tcu} == {
        (0.02, 3, True)
    }
    assert (sp.encoder.teeth, sp.encoder.sample_period_s, sp.encoder.average_samples) == (
        1024, 1e-3, 1,
    )  # fmt: skip


def test_the_default_file_matches_the_built_in_defaults() -> None:
    from tests.config.test_config import DEFAULT_TOML

    assert load_config(DEFAULT_TOML).sensors == load_config().sensors


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ("[sensors]\ninput_teeth = 0\n", "sensors.input_teeth", "greater than or equal to 1"),
        ("[sensors]\nsample_period_s = 0.0\n", "sensors.sample_period_s", "greater than 0"),
        ("[sensors]\naverage_samples = 17\n", "sensors.average_samples", "less than or equal"),
        ("[sensors]\nteeth = 60\n", "sensors.teeth", "not permitted"),
        ("[sensors.encoder]\nlines = 0\n", "sensors.encoder.lines", "greater than or equal"),
        ("[sensors]\nsample_period_s = 0.0205\n", "sensors.sample_period_s",
         "whole number (>= 1) of plant cycles of 0.001 s"),
        ("[sensors.encoder]\nsample_period_s = 0.0005\n", "sensors.encoder.sample_period_s",
         "whole number (>= 1) of plant cycles"),
    ],
)  # fmt: skip
def test_bad_values_name_file_field_and_reason(
    tmp_path: Path, text: str, field: str, reason: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.source == str(path)
    assert info.value.field == field
    assert reason in info.value.reason
