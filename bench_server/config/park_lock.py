"""Pydantic model of the ``[park_lock]`` section: park gear and pawl on the output shaft.

Defaults are estimates for a 9-tooth park gear of a passenger-car automatic (docs/models.md,
"Park lock"): seats below ``gap_angle_rad / drop_time_s = 10 rad/s`` (95 rpm at the output,
about 4 km/h), holds well beyond the 760-880 N*m of a 2.5 t car on a 30 % grade, and the
actuator can pull the pawl out up to about 980 N*m.  ``enabled = false`` (configs/paper.toml):
the plant then runs exactly as without a park lock.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

#: largest omega_n * h of the engaged contact (semi-implicit Euler is stable below 2)
MAX_OMEGA_H = 0.5
#: largest c * h / J of the contact's damping (explicit in the speed)
MAX_DAMPING_H = 0.5


class ParkLockConfig(BaseModel):
    """Park gear on the transmission output shaft and its pawl (park-by-wire)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    enabled: bool = Field(True, description="model the park lock (false: plant unchanged)")
    teeth: int = Field(9, ge=2, le=60, description="teeth z of the park gear")
    gap_angle_rad: float = Field(
        0.2, gt=0.0, description="usable gap angle theta_gap the pawl can enter (rad)"
    )
    gap_offset_rad: float = Field(
        0.0, ge=0.0, description="output shaft angle where the first gap begins (rad)"
    )
    backlash_rad: float = Field(
        0.1, ge=0.0, description="free play beta of the seated pawl in its gap (rad)"
    )
    drop_time_s: float = Field(
        0.02, gt=0.0, le=1.0, description="time t_drop for the pawl to drop into a gap (s)"
    )
    stiffness_nm_rad: float = Field(
        1.0e5, gt=0.0, description="contact stiffness k of the seated pawl (N*m/rad)"
    )
    damping_nm_s_rad: float = Field(
        200.0, ge=0.0, description="contact damping c of the seated pawl (N*m*s/rad)"
    )
    ratchet_impulse_nm_s: float = Field(
        0.02, ge=0.0, description="angular impulse of one flank throwing the pawl out (N*m*s)"
    )
    spring_force_n: float = Field(
        50.0, ge=0.0, description="spring force F_spring pushing the pawl in (N)"
    )
    flank_friction: float = Field(
        0.15, gt=0.0, le=1.0, description="friction coefficient mu_p of pawl on flank"
    )
    pitch_radius_m: float = Field(
        0.05, gt=0.0, le=0.5, description="radius r_park where the pawl meets the flank (m)"
    )
    release_force_n: float = Field(
        3000.0, ge=0.0, description="actuator force F_act pulling the pawl out, oil on (N)"
    )


def park_lock_problems(
    p: ParkLockConfig, h_s: float, inertia_kg_m2: float
) -> list[tuple[str, str]]:
    """Return the geometry problems and those of the engaged contact at step ``h_s``.

    ``inertia_kg_m2`` is the output machine's rotor inertia, the smallest inertia the
    contact can meet on the output shaft (the transmission only adds to it); fields are
    relative to ``park_lock``.
    """
    out: list[tuple[str, str]] = []
    pitch = 2.0 * math.pi / p.teeth
    for name, angle in (("gap_angle_rad", p.gap_angle_rad), ("backlash_rad", p.backlash_rad)):
        if angle >= pitch:
            out.append(
                (name, f"{angle:g} rad must be below the pitch 2 pi / teeth = {pitch:g} rad")
            )
    if p.release_force_n <= p.spring_force_n:
        out.append(
            (
                "release_force_n",
                f"{p.release_force_n:g} N cannot pull the pawl out against the spring "
                f"({p.spring_force_n:g} N) even unloaded",
            )
        )
    wh = math.sqrt(p.stiffness_nm_rad / inertia_kg_m2) * h_s
    if wh > MAX_OMEGA_H:
        k_max = (MAX_OMEGA_H / h_s) ** 2 * inertia_kg_m2
        out.append(
            (
                "stiffness_nm_rad",
                f"{p.stiffness_nm_rad:g} N*m/rad gives omega_n*h = {wh:.3g} with the output "
                f"inertia {inertia_kg_m2:g} kg*m^2 at h = {h_s:g} s; the contact needs "
                f"omega_n*h <= {MAX_OMEGA_H} (k <= {k_max:.4g} N*m/rad)",
            )
        )
    ch = p.damping_nm_s_rad * h_s / inertia_kg_m2
    if ch > MAX_DAMPING_H:
        out.append(
            (
                "damping_nm_s_rad",
                f"{p.damping_nm_s_rad:g} N*m*s/rad gives c*h/J = {ch:.3g} at h = {h_s:g} s; "
                f"the contact needs c*h/J <= {MAX_DAMPING_H}",
            )
        )
    return out
