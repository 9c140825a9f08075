"""Pydantic model of the ``[sensors]`` section: the speed sensors and the dyno encoders.

With ``enabled = false`` the TCU and the PLC read the plant's exact shaft speeds (as before
this section existed); with ``enabled = true`` they read pulse-wheel sensors and encoders
(:mod:`bench_server.plant.sensors`).  Defaults follow the 722.6 / 9G TCU sensors: 60 teeth,
both edges counted, a speed every 20 ms averaged over 3 samples, with direction.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field

from bench_server.plant.sensors import SensingParams, SensorParams

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig

Problem = tuple[str, str]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class EncoderConfig(_Model):
    """Speed encoders of the two dynamometers (what the PLC reads as dyno speeds)."""

    lines: int = Field(1024, ge=1, le=100_000, description="encoder lines per revolution")
    sample_period_s: float = Field(
        1e-3, gt=0.0, le=1.0, description="speed sample period of the PLC's counter (s)"
    )
    average_samples: int = Field(1, ge=1, le=16, description="samples in the moving mean")


class SensorsConfig(_Model):
    """Speed sensors of the transmission (read by the TCU) and the dyno encoders (PLC)."""

    enabled: bool = Field(
        True, description="TCU and PLC read sensors and encoders; false = exact plant speeds"
    )
    input_teeth: int = Field(60, ge=1, le=1000, description="teeth of the input-speed wheel")
    output_teeth: int = Field(60, ge=1, le=1000, description="teeth of the output-speed wheel")
    intermediate_teeth: int = Field(
        60, ge=1, le=1000, description="teeth of the intermediate-shaft wheel"
    )
    sample_period_s: float = Field(
        0.02, gt=0.0, le=1.0, description="TCU speed sample period T (s)"
    )
    average_samples: int = Field(3, ge=1, le=16, description="TCU samples in the moving mean")
    direction: bool = Field(
        True, description="the sensors report the direction (false: the magnitude only)"
    )
    encoder: EncoderConfig = Field(EncoderConfig(), description="dynamometer encoders")


def sensors_problems(cfg: BenchConfig) -> list[Problem]:
    """Sample periods the plant cycle cannot serve: shorter than a cycle, or not a multiple."""
    out: list[Problem] = []
    cycle = cfg.plant.cycle_s
    for field, t in (
        ("sensors.sample_period_s", cfg.sensors.sample_period_s),
        ("sensors.encoder.sample_period_s", cfg.sensors.encoder.sample_period_s),
    ):
        k = t / cycle
        if k < 1.0 - 1e-9 or abs(k - round(k)) > 1e-6:
            out.append(
                (field, f"{t:g} s must be a whole number (>= 1) of plant cycles of {cycle:g} s")
            )
    return out


def sensing_params(cfg: BenchConfig, force: bool = False) -> SensingParams | None:
    """Return the bench's sensors from ``[sensors]``; None while disabled (unless ``force``)."""
    sc = cfg.sensors
    if not (sc.enabled or force):
        return None
    tcu = tuple(
        SensorParams(z, sc.sample_period_s, sc.average_samples, sc.direction)
        for z in (sc.input_teeth, sc.output_teeth, sc.intermediate_teeth)
    )
    enc = sc.encoder
    return SensingParams(
        (tcu[0], tcu[1], tcu[2]),
        SensorParams(enc.lines, enc.sample_period_s, enc.average_samples, True),
    )
