"""Build the plant's frozen parameter records from a validated configuration."""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench_server.plant.lookup import LookupTable
from bench_server.plant.params import (
    ActuatorParams,
    FrictionCharacteristic,
    KpkiParams,
    Pt2Params,
)

if TYPE_CHECKING:
    from bench_server.config.schema import ActuatorConfig, BenchConfig, KpkiConfig, Pt2Config


def _pt2(cfg: Pt2Config) -> Pt2Params:
    return Pt2Params(omega_rad_s=cfg.omega_rad_s, damping=cfg.damping)


def actuator_params(cfg: ActuatorConfig) -> ActuatorParams:
    """Return the actuator record of a validated actuator section."""
    return ActuatorParams(
        p_base_bar=cfg.p_base_bar,
        p_rs_apply_bar=cfg.p_rs_apply_bar,
        dp_rs_apply_bar=cfg.dp_rs_apply_bar,
        p_rs_release_bar=cfg.p_rs_release_bar,
        dp_rs_release_bar=cfg.dp_rs_release_bar,
        t_gap_s=cfg.t_gap_s,
        p_max_bar=cfg.p_max_bar,
        pre_gap=_pt2(cfg.pre_gap_pt2),
        post_gap=_pt2(cfg.post_gap_pt2),
        valve=LookupTable(tuple(cfg.valve.current_ma), tuple(cfg.valve.pressure_bar)),
    )


def kpki_params(cfg: KpkiConfig) -> KpkiParams:
    """Return the kpki record of a validated friction section."""
    return KpkiParams(
        k_pi=cfg.k_pi_n_s_m,
        ti_s=cfg.ti_s,
        ni=cfg.ni,
        v0_plus=cfg.v0_plus_m_s,
        v0_minus=cfg.v0_minus_m_s,
    )


def benchmark_characteristic(cfg: BenchConfig) -> FrictionCharacteristic:
    """Return the linear contact of the mass-spring benchmark (normal force 1 N).

    With ``F_N = 1 N`` the coefficients equal the forces: ``mu_static = F_stick`` and a
    constant ``mu_slip = F_slip`` (the two levels of paper Fig. 8).
    """
    b = cfg.friction_benchmark
    return FrictionCharacteristic(
        mu_static=b.f_stick_n,
        mu_slip=LookupTable.constant(b.f_slip_n),
        geometry=1.0,
        stribeck_speed=b.stribeck_speed_m_s,
    )
