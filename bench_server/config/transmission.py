"""Pydantic models of a transmission description (``configs/at_9speed.toml``).

The file describes the unit under test: the gear set's structure, the shift elements'
physics and the friction solver.  Ratios and torque shares are computed from the structure
(``bench_server.plant.gearset``), never written here.
"""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, Strict, StrictFloat, model_validator

from bench_server.config.schema import ActuatorConfig
from bench_server.core.errors import BenchValueError

#: a TOML array of names (TOML arrays arrive as lists)
NameList = Annotated[tuple[str, ...], Strict(False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class SetConfig(_Model):
    """A simple planetary set."""

    name: str = Field(description="set name, e.g. P1 (members are S<k>, C<k>, R<k> by position)")
    z_sun: int = Field(gt=0, description="sun tooth count")
    z_ring: int = Field(gt=0, description="ring tooth count")

    @model_validator(mode="after")
    def _ring_larger(self) -> Self:
        if self.z_ring <= self.z_sun:
            raise BenchValueError(f"z_ring ({self.z_ring}) must exceed z_sun ({self.z_sun})")
        return self


class ShaftConfig(_Model):
    """A shaft: the members it couples permanently and its lumped inertia."""

    members: tuple[str, ...] = Field(min_length=1, strict=False, description="members on it")
    inertia_kg_m2: float = Field(gt=0.0, description="lumped inertia of the shaft (kg*m^2)")


class ElementConfig(_Model):
    """A shift element of the structure."""

    kind: Literal["clutch", "brake"] = Field(description="clutch joins two shafts, brake one")
    shafts: tuple[str, ...] = Field(
        min_length=1, max_length=2, strict=False, description="shaft(s) it acts on"
    )


class GearsetConfig(_Model):
    """Structure of the gear train."""

    input_shaft: str = Field(description="shaft of the input machine")
    output_shaft: str = Field(description="shaft of the output machine")
    sets: tuple[SetConfig, ...] = Field(min_length=1, strict=False, description="planetary sets")
    shafts: dict[str, ShaftConfig] = Field(description="shaft name -> members and inertia")
    elements: dict[str, ElementConfig] = Field(description="shift element name -> structure")
    gears: dict[str, NameList] = Field(description="gear name -> engaged shift elements")


class MuTableConfig(_Model):
    """Slip friction coefficient over |relative speed|."""

    speed_rad_s: tuple[StrictFloat, ...] = Field(
        min_length=1, strict=False, description="breakpoints of |w_rel| (rad/s), increasing"
    )
    mu: tuple[StrictFloat, ...] = Field(
        min_length=1, strict=False, description="slip coefficient at each breakpoint"
    )

    @model_validator(mode="after")
    def _shape(self) -> Self:
        if len(self.speed_rad_s) != len(self.mu):
            raise BenchValueError("speed_rad_s and mu need the same length")
        if any(b <= a for a, b in zip(self.speed_rad_s, self.speed_rad_s[1:], strict=False)):
            raise BenchValueError("speed_rad_s must be strictly increasing")
        if min(self.mu) <= 0.0:
            raise BenchValueError("mu must be positive")
        return self


class ShiftElementConfig(_Model):
    """Physics of one shift element (geometry estimates of docs/configuration.md)."""

    n_surfaces: int = Field(gt=0, description="friction surfaces N")
    r_inner_m: float = Field(gt=0.0, description="inner lining radius r_i (m)")
    r_outer_m: float = Field(gt=0.0, description="outer lining radius r_a (m)")
    piston_area_m2: float = Field(gt=0.0, description="piston area A (m^2)")
    mu_static: float = Field(gt=0.0, description="friction coefficient at zero slip")
    mu_slip: MuTableConfig = Field(description="slip coefficient over |w_rel|")
    drag_torque_nm: float = Field(ge=0.0, description="drag torque of the open element (N*m)")

    @model_validator(mode="after")
    def _radii(self) -> Self:
        if self.r_inner_m >= self.r_outer_m:
            raise BenchValueError(
                f"r_inner_m ({self.r_inner_m}) must be below r_outer_m ({self.r_outer_m})"
            )
        return self


class FrictionSolverConfig(_Model):
    """The coupled kpki loop of the engaged elements (see ``bench_server.plant.gains``)."""

    kappa: float = Field(
        0.6, gt=0.0, lt=1.0, description="loop gain times h over effective inertia (paper: 0.6)"
    )
    ti_s: float = Field(2e-3, gt=0.0, description="integral time Ti of every slip mode (s)")
    ni: float = Field(0.9, gt=0.0, description="anti-windup factor Ni")
    v0_plus_rad_s: float = Field(
        2.0, gt=0.0, description="stick -> slip speed v0+ (rad/s), above the peak stick slip"
    )
    v0_minus_rad_s: float = Field(
        0.05, gt=0.0, description="slip -> stick speed v0- (rad/s), below v0+"
    )


class TransmissionConfig(_Model):
    """A whole transmission description file."""

    gearset: GearsetConfig = Field(description="gear train structure")
    actuator: ActuatorConfig = Field(
        ActuatorConfig(), description="hydraulic actuator shared by the shift elements"
    )
    shift_elements: dict[str, ShiftElementConfig] = Field(
        description="physics per shift element (every element of the gear set)"
    )
    friction: FrictionSolverConfig = Field(
        FrictionSolverConfig(), description="coupled kpki friction loop"
    )
