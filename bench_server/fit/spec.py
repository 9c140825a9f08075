"""The calibration spec (``bench-server fit SPEC.toml``): recordings, parameters, residuals, solver.

Validated once; every error is a :class:`~bench_server.core.errors.ConfigError` naming the
spec file, the field and the reason.  Files named in the spec are relative to it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from bench_server.config.loader import read_toml, validation_error
from bench_server.core.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ChannelMap(_Model):
    """Where a bench signal is in a user's file: the measured channel and its unit."""

    signal: str = Field(description="bench signal, e.g. w_in_rad_s or valve_command_ma.K27")
    channel: str = Field(description="the channel's name in the recording")
    unit: str | None = Field(None, description="its unit (default: the file's, else the bench's)")
    scale: float = Field(1.0, description="factor applied after the unit conversion (a sign)")


class Residual(_Model):
    """A signal to match: ``weight * (simulated - measured) / scale`` per sample in a window."""

    signal: str
    weight: float = Field(1.0, gt=0.0, description="relative weight")
    scale: float | None = Field(
        None, gt=0.0, description="normalisation in the signal's unit (default: its range)"
    )


class StartState(_Model):
    """The plant's state at the recording's first sample (default: the configuration's [start])."""

    gear: str | None = None
    output_speed_rad_s: float | None = None
    pressure_bar: float | None = Field(None, ge=0.0)


class Recording(_Model):
    """One recorded run: its file, its channels, the windows to match, the signals to match."""

    file: str = Field(description="plant.mf4 (MDF 4) or a CSV file")
    name: str | None = Field(
        None, description="for figures and stages (default: a plant.mf4's folder, else the stem)"
    )
    format: Literal["mf4", "csv"] | None = Field(None, description="default: by suffix")
    time_channel: str = Field("t_s", description="CSV: the time column (s)")
    channels: tuple[ChannelMap, ...] = ()
    windows: tuple[tuple[float, float], ...] = Field(
        (), description="[from, to] in s; default: the whole recording"
    )
    start: StartState = StartState()
    hold_bar: float | None = Field(
        None, gt=0.0, description="pressure of a gear command's elements (default: [start])"
    )
    residuals: tuple[Residual, ...] = Field(min_length=1)

    @field_validator("residuals", mode="before")
    @classmethod
    def _names(cls, v: Any) -> Any:
        if isinstance(v, (list, tuple)):
            return [{"signal": r} if isinstance(r, str) else r for r in v]
        return v

    @field_validator("windows")
    @classmethod
    def _windows(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        for i, (a, b) in enumerate(v):
            if not a < b:
                raise ValueError(f"window {i} [{a}, {b}] is empty: from must be below to")
        return v


class Parameter(_Model):
    """A value to estimate, by its path (``bench_server.fit.paths``), with bounds."""

    path: str
    name: str | None = Field(None, description="in the report (default: the path)")
    lower: float
    upper: float
    start: float | None = Field(None, description="default: the configuration's value")

    @model_validator(mode="after")
    def _bounds(self) -> Self:
        if not self.lower < self.upper:
            raise ValueError(f"lower {self.lower:g} must be below upper {self.upper:g}")
        if self.start is not None and not self.lower <= self.start <= self.upper:
            raise ValueError(
                f"start {self.start:g} is outside the bounds [{self.lower:g}, {self.upper:g}]"
            )
        return self

    @property
    def label(self) -> str:
        """The name in the report."""
        return self.name or self.path


class Stage(_Model):
    """A fit of some parameters to some recordings, before the final fit of all to all."""

    parameters: tuple[str, ...] = Field(min_length=1, description="their names")
    recordings: tuple[str, ...] = Field(min_length=1, description="their names")


class Solver(_Model):
    """scipy.optimize.least_squares (trust-region reflective, with the bounds)."""

    stages: tuple[Stage, ...] = Field((), description="fitted in order before the final fit")
    max_evaluations: int = Field(
        60, ge=1, le=100_000, description="solver iterations per least-squares run at most"
    )
    cma_evaluations: int = Field(
        0, ge=0, le=1_000_000, description="CMA-ES candidates after the fit (0: none)"
    )
    diff_steps: tuple[float, ...] = Field(
        (1e-2, 3e-3, 1e-3, 3e-4),
        min_length=1,
        description="relative steps of a Jacobian's columns: the final fit once with each",
    )
    ftol: float = Field(1e-8, gt=0.0)
    xtol: float = Field(1e-8, gt=0.0)
    gtol: float = Field(1e-8, gt=0.0)
    regularisation: float = Field(
        0.0, ge=0.0, description="weight of (value - start) / start rows, one per parameter"
    )
    identifiable_rel_stderr: float = Field(
        0.1, gt=0.0, description="a parameter whose stderr / value exceeds this is flagged"
    )
    identifiable_max_corr: float = Field(
        0.98, gt=0.0, le=1.0, description="a parameter this correlated with another is flagged"
    )


class FitSpec(_Model):
    """A whole calibration."""

    config: str | None = Field(None, description="base configuration (default: built-in)")
    recordings: tuple[Recording, ...] = Field(min_length=1)
    parameters: tuple[Parameter, ...] = Field(min_length=1)
    solver: Solver = Solver()

    @model_validator(mode="after")
    def _unique(self) -> Self:
        labels = [p.label for p in self.parameters]
        for i, lab in enumerate(labels):
            if lab in labels[:i]:
                raise ValueError(f"parameter {lab!r} is given twice")
        return self


def load_spec(path: str | Path) -> FitSpec:
    """Read and validate a spec file.

    :raises ConfigError: naming the file, the field and the reason.
    """
    data = read_toml(Path(path))
    try:
        return FitSpec.model_validate(data)
    except ValidationError as err:
        field, reason = validation_error(err)
        raise ConfigError(str(path), field, reason.removeprefix("Value error, ")) from err


def relative(spec_path: str | Path, name: str) -> Path:
    """Return a file named in the spec, relative to the spec's folder."""
    p = Path(name)
    return p if p.is_absolute() else Path(spec_path).parent / p
