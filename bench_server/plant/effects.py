"""Parameters of the non-ideal effects and their packing for the kernel.

Every effect has an ``enabled`` flag; :class:`EffectsParams` with its defaults has all of
them off, the ideal bench of the paper.  ``bench_server.config`` builds these records from the
``[oil]``, ``[drag]``, ``[losses]``, ``[supply]``, ``[shafts]`` and ``[friction_characteristic]``
sections.  The equations are in :mod:`bench_server.plant.models.oil`, ``.losses``,
``.supply`` and ``.shafts``; docs/models.md lists the defaults and where they come from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import pi
from typing import TYPE_CHECKING

import numpy as np

from bench_server.plant.efficiency import efficiency_table
from bench_server.plant.lookup import LookupTable
from bench_server.plant.models import effects as fx_cols
from bench_server.plant.models.effects import D_COLUMNS, D_VFILL, D_VISC, X_COLUMNS
from bench_server.plant.models.lookup import tables
from bench_server.plant.models.oil import walther
from bench_server.plant.models.pure import python

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

F64 = np.float64
WALTHER = python(walther)


@dataclass(frozen=True, slots=True)
class OilParams:
    """Sump temperature and the oil's properties (Walther constants of a 9-speed ATF fit)."""

    enabled: bool = False
    walther_a: float = 8.9928
    walther_b: float = 3.5614
    density_40c_kg_m3: float = 850.0
    density_slope_kg_m3_k: float = 0.65
    capacity_j_k: float = 20_000.0
    set_point_c: float = 80.0
    initial_c: float = 80.0
    conditioning_w_k: float = 2000.0
    heater_w: float = 6000.0
    cooler_w: float = 10_000.0
    reference_c: float = 80.0
    fill_exponent: float = 0.4


@dataclass(frozen=True, slots=True)
class DragParams:
    """Viscous drag of open elements: clearance per gap, aeration onset and exponent."""

    enabled: bool = False
    clearance_m: float = 2e-4
    aeration_speed_rad_s: float = 150.0
    aeration_exponent: float = 1.0
    clearance_factor: dict[str, float] = field(default_factory=dict)  # per element (defects)


@dataclass(frozen=True, slots=True)
class LossParams:
    """Mesh, spin and pump losses on the input shaft."""

    enabled: bool = False
    mesh_efficiency: tuple[float, ...] = ()  # carrier-fixed, per planetary set (empty: 0.97)
    spin_torque_nm: float = 0.5
    spin_viscous_nm_s: float = 2.8e-4  # N*m per (mm^2/s * rad/s)
    smoothing_rad_s: float = 1.0
    pump_displacement_m3: float = 12e-6  # per revolution
    pump_efficiency: float = 0.85  # hydro-mechanical


@dataclass(frozen=True, slots=True)
class SupplyParams:
    """Mechanical and electric pump, line-pressure regulator, leakage and lube flow."""

    enabled: bool = False
    volumetric_efficiency: float = 0.9
    electric_pump_m3_s: float = 4.0 / 60_000.0
    line_pressure_bar: float = 20.0
    leak_m3_s_bar: float = 2.5e-6
    lube_m3_s: float = 2.0 / 60_000.0
    time_constant_s: float = 0.02
    stroke_m: float = 1.5e-3
    pump_factor: float = 1.0  # delivery of the pump relative to its design (a worn pump < 1)


@dataclass(frozen=True, slots=True)
class ShaftParams:
    """Torsional stiffness and damping of the input and output shafts."""

    enabled: bool = False
    input_stiffness_nm_rad: float = 50_000.0
    input_damping_nm_s_rad: float = 4.0
    output_stiffness_nm_rad: float = 20_000.0
    output_damping_nm_s_rad: float = 6.0


def _rising() -> LookupTable:
    return LookupTable((0.0, 20.0, 100.0, 200.0), (0.11, 0.12, 0.13, 0.135))


@dataclass(frozen=True, slots=True)
class FrictionCharacteristicParams:
    """mu(slip, T) = mu_slip(slip) * factor(T), the same for every element unless overridden."""

    enabled: bool = False
    mu_static: float = 0.12
    mu_slip: LookupTable = field(default_factory=_rising)
    temperature: LookupTable = field(default_factory=lambda: LookupTable((29.0, 65.0), (1.32, 1.0)))


@dataclass(frozen=True, slots=True)
class EffectsParams:
    """All non-ideal effects of the bench (every one off by default: the ideal bench)."""

    oil: OilParams = field(default_factory=OilParams)
    drag: DragParams = field(default_factory=DragParams)
    losses: LossParams = field(default_factory=LossParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    shafts: ShaftParams = field(default_factory=ShaftParams)
    friction: FrictionCharacteristicParams = field(default_factory=FrictionCharacteristicParams)


def pack_effects(p: BenchParams) -> tuple[NDArray[F64], NDArray[F64], NDArray[F64], NDArray[F64]]:
    """Return ``(fx, dr, eta, mu_t)`` for the kernel (columns in models/effects.py)."""
    ef = p.effects
    c = fx_cols
    fx = np.zeros(X_COLUMNS)
    o, d, lo, su, sh = ef.oil, ef.drag, ef.losses, ef.supply, ef.shafts
    for col, on in ((c.X_ON_OIL, o.enabled), (c.X_ON_DRAG, d.enabled), (c.X_ON_LOSS, lo.enabled),
                    (c.X_ON_SUPPLY, su.enabled), (c.X_ON_SHAFT, sh.enabled),
                    (c.X_ON_MU, ef.friction.enabled)):  # fmt: skip
        fx[col] = 1.0 if on else 0.0
    fx[[c.X_WA, c.X_WB, c.X_RHO40, c.X_DRHO, c.X_COIL]] = (
        o.walther_a, o.walther_b, o.density_40c_kg_m3, o.density_slope_kg_m3_k, o.capacity_j_k,
    )  # fmt: skip
    fx[[c.X_TSET, c.X_KCOND, c.X_PHEAT, c.X_PCOOL, c.X_TREF, c.X_NFILL]] = (
        o.set_point_c, o.conditioning_w_k, o.heater_w, o.cooler_w, o.reference_c,
        o.fill_exponent,
    )  # fmt: skip
    fx[c.X_NUREF] = WALTHER(o.reference_c, o.walther_a, o.walther_b)
    fx[[c.X_WCRIT, c.X_KAER]] = d.aeration_speed_rad_s, d.aeration_exponent
    disp = lo.pump_displacement_m3 / (2.0 * pi)
    fx[[c.X_TSPIN, c.X_CSPIN, c.X_WEPS, c.X_PUMP_D, c.X_PUMP_ETA]] = (
        lo.spin_torque_nm, lo.spin_viscous_nm_s, lo.smoothing_rad_s, disp, lo.pump_efficiency,
    )  # fmt: skip
    fx[[c.X_ETAV, c.X_QAUX, c.X_PREG, c.X_LEAK, c.X_QLUBE, c.X_TLINE, c.X_PLINE0]] = (
        su.volumetric_efficiency * su.pump_factor, su.electric_pump_m3_s, su.line_pressure_bar,
        su.leak_m3_s_bar, su.lube_m3_s, su.time_constant_s, su.line_pressure_bar,
    )  # fmt: skip
    fx[[c.X_KIN, c.X_CIN, c.X_KOUT, c.X_COUT, c.X_JDIN, c.X_JDOUT]] = (
        sh.input_stiffness_nm_rad, sh.input_damping_nm_s_rad, sh.output_stiffness_nm_rad,
        sh.output_damping_nm_s_rad, p.input_dyno.inertia_kg_m2, p.output_dyno.inertia_kg_m2,
    )  # fmt: skip
    dr = np.zeros((len(p.elements), D_COLUMNS))
    for k, e in enumerate(p.elements):
        gap = d.clearance_m * d.clearance_factor.get(e.name, 1.0)
        dr[k, D_VISC] = pi * e.n_surfaces * (e.r_outer_m**4 - e.r_inner_m**4) / (2.0 * gap)
        dr[k, D_VFILL] = e.piston_area_m2 * su.stroke_m
    n_sets = len(p.train.spec.sets)
    eta0 = lo.mesh_efficiency or (0.97,) * n_sets
    eta = efficiency_table(p.train, eta0)
    t = ef.friction.temperature
    return fx, dr, eta, tables([(t.x, t.y)])
