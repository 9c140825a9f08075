"""The non-ideal bench's signals can be recorded and published like the others."""

from __future__ import annotations

from bench_server.config import load_config
from bench_server.io.recorder import record_channels, record_values
from bench_server.plant.ports import PlantOutputs

NEW = ("oil_temperature_c", "line_pressure_bar", "w_dyno_in_rad_s", "w_dyno_out_rad_s")


def test_the_effects_signals_are_channels_with_their_units() -> None:
    assert record_channels(NEW, ("K81",), ("IN",)) == [
        ("oil_temperature_c", "degC"), ("line_pressure_bar", "bar"),
        ("w_dyno_in_rad_s", "rad/s"), ("w_dyno_out_rad_s", "rad/s"),
    ]  # fmt: skip
    out = PlantOutputs(0.0, (0.0,), 1.0, 2.0, 0.0, 0.0, (0.0,), ("S1",), (0.0,), (0.0,), 0.0, 0.0,
                       81.5, 19.75, 231.0, 99.5)  # fmt: skip
    assert record_values(NEW, out) == [81.5, 19.75, 231.0, 99.5]


def test_the_configuration_accepts_them_for_telemetry_and_recording() -> None:
    over = {"telemetry.signals": (list(NEW), "t"), "record.signals": (list(NEW), "t")}
    cfg = load_config(overrides=over)
    assert tuple(cfg.telemetry.signals) == tuple(cfg.record.signals) == NEW
