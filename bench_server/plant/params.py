"""Frozen parameter records of the plant components.

These are plain dataclasses: ``bench_server.config`` validates the TOML files with pydantic
and builds these records; the plant never sees pydantic.  The defaults are the engineering
estimates of docs/configuration.md (actuator) and the paper's friction set-up (section 2.2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from bench_server.plant.lookup import LookupTable
from bench_server.plant.models.pure import python
from bench_server.plant.models.shift_element import capacity

#: eq. 6 uncompiled (the same source): a compiled call from Python costs ~4x more
CAPACITY = python(capacity)


@dataclass(frozen=True, slots=True)
class Pt2Params:
    """Second-order lag ``y'' = w0^2 (u - y) - 2 zeta w0 y'``.

    :param omega_rad_s: natural angular frequency w0.
    :param damping: damping ratio zeta.
    """

    omega_rad_s: float
    damping: float


def _default_valve() -> LookupTable:
    return LookupTable((0.0, 1000.0), (0.0, 16.0))


@dataclass(frozen=True, slots=True)
class ActuatorParams:
    """Clutch actuator of paper section 2.1 (pressures gauge, in bar).

    :param p_base_bar: base pressure p_b of state S1 (de-aeration).
    :param p_rs_apply_bar: apply plateau p_rs^a reached when the gap is covered (s = 1).
    :param dp_rs_apply_bar: rise of the apply plateau over the stroke, so the S2 output runs
        from ``p_rs^a - dp`` at s = 0 to ``p_rs^a`` at s = 1.
    :param p_rs_release_bar: release plateau p_rs^d at s = 1 (lower than p_rs^a: piston
        friction now acts against the spring).
    :param dp_rs_release_bar: fall of the release plateau over the stroke, so the S4 output
        runs from ``p_rs^d`` at s = 1 to ``p_rs^d - dp`` at s = 0.
    :param t_gap_s: time to cover the gap between plunger and discs.
    :param p_max_bar: largest pressure the actuator can hold (relief valve).
    :param pre_gap: PT2 of the pressure build-up before the gap is covered.
    :param post_gap: PT2 of the pressure build-up once the plunger touches the discs.
    :param valve: valve characteristic, command (mA) -> target pressure p_set (bar).
    """

    p_base_bar: float = 0.2
    p_rs_apply_bar: float = 1.5
    dp_rs_apply_bar: float = 0.2
    p_rs_release_bar: float = 1.1
    dp_rs_release_bar: float = 0.2
    t_gap_s: float = 0.3
    p_max_bar: float = 20.0
    pre_gap: Pt2Params = field(default_factory=lambda: Pt2Params(100.0, 0.9))
    post_gap: Pt2Params = field(default_factory=lambda: Pt2Params(50.0, 1.0))
    valve: LookupTable = field(default_factory=_default_valve)


@dataclass(frozen=True, slots=True)
class KpkiParams:
    """Extended kpki friction model (paper section 2.2, docs/models.md).

    Units are those of the contact: N*s/m and m/s for a linear contact, N*m*s/rad and rad/s
    for a rotational one.

    :param k_pi: PI gain K_PI.
    :param ti_s: integral time Ti.
    :param ni: anti-windup tracking factor Ni (Modelica LimPID, tracking time Ni*Ti).
    :param v0_plus: stick -> slip switch speed v0+.
    :param v0_minus: slip -> stick switch speed v0- (much smaller than v0+).
    """

    k_pi: float = 600.0
    ti_s: float = 2e-3
    ni: float = 0.9
    v0_plus: float = 5e-4
    v0_minus: float = 1e-5


@dataclass(frozen=True, slots=True)
class FrictionCharacteristic:
    """Friction coefficient over relative speed and the contact geometry.

    The limit force (or torque) of a contact is ``geometry * mu * f_normal``: for a linear
    contact ``geometry = 1``; for a multi-disc clutch ``geometry = N (r_i + r_a) / 2`` (paper
    eq. 6), so that the limit is the clutch torque capacity T_cap.

    :param mu_static: peak coefficient at zero relative speed (stick level).
    :param mu_slip: slip coefficient over ``|v_rel|`` (slip level).
    :param geometry: ``1`` (linear) or the effective radius sum ``N (r_i + r_a)/2`` in m.
    :param stribeck_speed: decay speed of the peak for models that need a continuous
        characteristic (the tanh model): ``mu(v) = mu_slip(v) + (mu_static - mu_slip(v))
        exp(-|v|/v_s)``.  The kpki and event models use the two levels directly.
    """

    mu_static: float
    mu_slip: LookupTable
    geometry: float = 1.0
    stribeck_speed: float = 1e-3

    def stick_limit(self, f_normal: float) -> float:
        """Return the largest force the contact holds while stuck (eq. 6 with mu_static)."""
        return float(CAPACITY(self.geometry, self.mu_static, f_normal))

    def slip_limit(self, speed: float, f_normal: float) -> float:
        """Return the force the contact transmits while sliding at ``|v_rel| = speed`` (eq. 6)."""
        return float(CAPACITY(self.geometry, self.mu_slip(speed), f_normal))
