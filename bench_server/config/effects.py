"""Pydantic models of the non-ideal effects: oil, drag, losses, supply, shafts, friction.

Each section has ``enabled``; ``configs/paper.toml`` switches every one off (the paper's
ideal bench).  Defaults and sources are in docs/models.md.  :func:`effects_params` builds
the plant's :class:`~bench_server.plant.effects.EffectsParams`; :func:`shaft_problems`
checks that the compliant shafts stay stable at the solver step.
"""

from __future__ import annotations

from itertools import pairwise
from math import sqrt
from typing import TYPE_CHECKING, Self

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, model_validator

from bench_server.core.errors import BenchValueError
from bench_server.plant.effects import (
    DragParams,
    EffectsParams,
    FrictionCharacteristicParams,
    LossParams,
    OilParams,
    ShaftParams,
    SupplyParams,
)
from bench_server.plant.lookup import LookupTable

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig

ON = True  # the effects' default; configs/paper.toml switches them off explicitly


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _table(x: tuple[float, ...], y: tuple[float, ...], xname: str) -> None:
    if len(x) != len(y):
        raise BenchValueError(f"{xname} has {len(x)} entries, the values {len(y)}")
    if any(b <= a for a, b in pairwise(x)):
        raise BenchValueError(f"{xname} must be strictly increasing")


class OilConfig(_Model):
    """Sump temperature (lumped), the bench's oil conditioning, viscosity (Walther)."""

    enabled: bool = Field(ON, description="oil properties follow the sump temperature")
    walther_a: float = Field(8.9928, description="Walther constant A (log10 log10(nu+0.7))")
    walther_b: float = Field(3.5614, gt=0.0, description="Walther constant B (per log10 K)")
    density_40c_kg_m3: float = Field(850.0, gt=0.0, description="density at 40 degC")
    density_slope_kg_m3_k: float = Field(0.65, ge=0.0, description="density fall per K")
    capacity_j_k: float = Field(20_000.0, gt=0.0, description="heat capacity of the sump")
    set_point_c: float = Field(
        80.0, ge=-40.0, le=150.0, description="conditioning set point (degC; PLC tag)"
    )
    initial_c: float = Field(80.0, ge=-40.0, le=150.0, description="temperature at start")
    conditioning_w_k: float = Field(2000.0, ge=0.0, description="conditioning gain (W/K)")
    heater_w: float = Field(6000.0, ge=0.0, description="largest heating power (W)")
    cooler_w: float = Field(10_000.0, ge=0.0, description="largest cooling power (W)")
    reference_c: float = Field(
        80.0, ge=-40.0, le=150.0, description="temperature at which t_gap and mu hold"
    )
    fill_exponent: float = Field(
        0.4, ge=0.0, le=2.0, description="fill time ~ nu^n (fit of TCU fill-time maps)"
    )


class DragConfig(_Model):
    """Viscous drag of the open shift elements (flooded gaps, aeration above w_c)."""

    enabled: bool = Field(ON, description="viscous drag replaces the constant drag torques")
    clearance_m: float = Field(2e-4, gt=0.0, le=5e-3, description="clearance per gap (m)")
    aeration_speed_rad_s: float = Field(
        150.0, gt=0.0, description="slip speed above which the gap aerates (rad/s)"
    )
    aeration_exponent: float = Field(1.0, ge=0.0, description="fall-off exponent k")


class LossesConfig(_Model):
    """Mesh (load-dependent), spin and pump losses on the input shaft."""

    enabled: bool = Field(ON, description="mesh, spin and pump losses")
    mesh_efficiency: tuple[StrictFloat, ...] = Field(
        (),
        strict=False,
        description="carrier-fixed efficiency per planetary set (empty: 0.97 each)",
    )
    spin_torque_nm: float = Field(0.5, ge=0.0, description="bearings and seals at rest (N*m)")
    spin_viscous_nm_s: float = Field(
        2.8e-4, ge=0.0, description="churning per (mm^2/s * rad/s) (N*m)"
    )
    smoothing_rad_s: float = Field(1.0, gt=0.0, description="loss torques fade out below")
    pump_displacement_m3: float = Field(
        12e-6, ge=0.0, description="mechanical pump displacement per revolution (m^3)"
    )
    pump_efficiency: float = Field(0.85, gt=0.0, le=1.0, description="hydro-mechanical")

    @model_validator(mode="after")
    def _etas(self) -> Self:
        if any(not 0.0 < e <= 1.0 for e in self.mesh_efficiency):
            raise BenchValueError("every mesh_efficiency must lie in (0, 1]")
        return self


class SupplyConfig(_Model):
    """Hydraulic supply: pumps, line-pressure regulator, leakage, lube."""

    enabled: bool = Field(ON, description="line pressure from the pumps; fills share the flow")
    volumetric_efficiency: float = Field(0.9, gt=0.0, le=1.0, description="of the mech. pump")
    electric_pump_l_min: float = Field(4.0, ge=0.0, description="electric pump flow (L/min)")
    line_pressure_bar: float = Field(20.0, gt=0.0, description="regulated line pressure (bar)")
    leak_l_min_bar: float = Field(
        0.15, ge=0.0, description="leakage per bar at the reference viscosity (L/min/bar)"
    )
    lube_l_min: float = Field(2.0, ge=0.0, description="lube circuit flow (L/min)")
    time_constant_s: float = Field(0.02, gt=0.0, description="line pressure time constant")
    stroke_m: float = Field(1.5e-3, gt=0.0, description="piston stroke of every actuator (m)")

    @model_validator(mode="after")
    def _conductance(self) -> Self:
        if self.leak_l_min_bar == 0.0 and self.lube_l_min == 0.0:
            raise BenchValueError("leak_l_min_bar and lube_l_min cannot both be 0")
        return self


class ShaftsConfig(_Model):
    """Torsional stiffness and damping of the input and output shafts."""

    enabled: bool = Field(ON, description="compliant shafts between dynos and transmission")
    input_stiffness_nm_rad: float = Field(50_000.0, gt=0.0, description="input shaft k")
    input_damping_nm_s_rad: float = Field(4.0, ge=0.0, description="input shaft c")
    output_stiffness_nm_rad: float = Field(20_000.0, gt=0.0, description="output shaft k")
    output_damping_nm_s_rad: float = Field(6.0, ge=0.0, description="output shaft c")


class ElementCharacteristicConfig(_Model):
    """One element's own mu_slip(slip) and stick level (its temperature factor is shared)."""

    mu_static: float = Field(gt=0.0, description="stick level")
    speed_rad_s: tuple[StrictFloat, ...] = Field(
        min_length=1, strict=False, description="slip breakpoints"
    )
    mu: tuple[StrictFloat, ...] = Field(min_length=1, strict=False, description="mu_slip there")

    @model_validator(mode="after")
    def _table(self) -> Self:
        _table(self.speed_rad_s, self.mu, "speed_rad_s")
        if min(self.mu) <= 0.0:
            raise BenchValueError("mu must be positive")
        return self


class FrictionCharacteristicConfig(_Model):
    """mu(slip, T) = mu_slip(slip) * factor(T) for every element (replaces the file's)."""

    enabled: bool = Field(ON, description="this characteristic replaces the transmission's")
    mu_static: float = Field(0.12, gt=0.0, description="stick level")
    speed_rad_s: tuple[StrictFloat, ...] = Field(
        (0.0, 20.0, 100.0, 200.0), min_length=1, strict=False, description="slip breakpoints"
    )
    mu: tuple[StrictFloat, ...] = Field(
        (0.11, 0.12, 0.13, 0.135), min_length=1, strict=False, description="mu_slip there"
    )
    temperature_c: tuple[StrictFloat, ...] = Field(
        (29.0, 65.0), min_length=1, strict=False, description="temperature breakpoints"
    )
    factor: tuple[StrictFloat, ...] = Field(
        (1.32, 1.0), min_length=1, strict=False, description="factor on mu there"
    )
    elements: dict[str, ElementCharacteristicConfig] = Field(
        default_factory=dict, description="element name -> its own characteristic"
    )

    @model_validator(mode="after")
    def _tables(self) -> Self:
        _table(self.speed_rad_s, self.mu, "speed_rad_s")
        _table(self.temperature_c, self.factor, "temperature_c")
        if min(self.mu) <= 0.0 or min(self.factor) <= 0.0:
            raise BenchValueError("mu and factor must be positive")
        return self


L_MIN = 1.0 / 60_000.0  # m^3/s per L/min


def effects_params(cfg: BenchConfig) -> EffectsParams:
    """Build the plant's effect parameters from the validated configuration."""
    o, d, lo, su, sh, fc = (
        cfg.oil, cfg.drag, cfg.losses, cfg.supply, cfg.shafts, cfg.friction_characteristic,
    )  # fmt: skip
    return EffectsParams(
        oil=OilParams(**o.model_dump()),
        drag=DragParams(d.enabled, d.clearance_m, d.aeration_speed_rad_s, d.aeration_exponent),
        losses=LossParams(**lo.model_dump()),
        supply=SupplyParams(
            enabled=su.enabled,
            volumetric_efficiency=su.volumetric_efficiency,
            electric_pump_m3_s=su.electric_pump_l_min * L_MIN,
            line_pressure_bar=su.line_pressure_bar,
            leak_m3_s_bar=su.leak_l_min_bar * L_MIN,
            lube_m3_s=su.lube_l_min * L_MIN,
            time_constant_s=su.time_constant_s,
            stroke_m=su.stroke_m,
        ),
        shafts=ShaftParams(**sh.model_dump()),
        friction=FrictionCharacteristicParams(
            enabled=fc.enabled,
            mu_static=fc.mu_static,
            mu_slip=LookupTable(fc.speed_rad_s, fc.mu),
            temperature=LookupTable(fc.temperature_c, fc.factor),
        ),
    )


def shaft_problems(
    sh: ShaftsConfig, m: NDArray[np.float64], j_in: float, j_out: float, h: float
) -> list[tuple[str, str]]:
    """Check the shafts' modes at step ``h`` against the smallest inertia they see.

    ``m`` is the transmission's reduced inertia without the dynos; a spring between an
    inertia ``J`` and a much larger one has ``w_n = sqrt(k / J)``; the semi-implicit step is
    accurate for ``w_n h <= 0.5`` and the explicit damping for ``c h / J <= 0.5``.
    """
    out = []
    for side, j_t, j_d, k, c in (
        ("input", m[0, 0], j_in, sh.input_stiffness_nm_rad, sh.input_damping_nm_s_rad),
        ("output", m[1, 1], j_out, sh.output_stiffness_nm_rad, sh.output_damping_nm_s_rad),
    ):
        j = min(j_t, j_d)
        wh = sqrt(k / j) * h
        if wh > 0.5:
            out.append((f"shafts.{side}_stiffness_nm_rad",
                        f"{k:g} N*m/rad on {j:.3g} kg*m^2 gives w_n h = {wh:.2f} > 0.5 at "
                        f"h = {h:g} s"))  # fmt: skip
        elif c * h / j > 0.5:
            out.append((f"shafts.{side}_damping_nm_s_rad",
                        f"{c:g} N*m*s/rad on {j:.3g} kg*m^2 gives c h / J = {c * h / j:.2f} "
                        f"> 0.5 at h = {h:g} s"))  # fmt: skip
    return out
