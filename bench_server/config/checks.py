"""Cross-field physics checks of a :class:`BenchConfig`.

Each check returns ``(field, reason)`` pairs; an empty list means the configuration is
physically possible and numerically sound for the configured solver step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench_server.config.park_lock import park_lock_problems
from bench_server.config.sensors import sensors_problems
from bench_server.plant.poles import euler_check, k_pi_min, kpki_poles

if TYPE_CHECKING:
    from bench_server.config.schema import ActuatorConfig, BenchConfig, Pt2Config

Problem = tuple[str, str]


def _pt2_problems(name: str, pt2: Pt2Config, h_s: float) -> list[Problem]:
    w, z = pt2.omega_rad_s, pt2.damping
    root = complex(z * z - 1.0) ** 0.5
    poles = (-w * (z - root), -w * (z + root))
    chk = euler_check(poles, h_s)
    if not chk.stable:
        return [
            (f"{name}.omega_rad_s", f"{w} rad/s is unstable with explicit Euler at h = {h_s} s")
        ]
    return []


def actuator_problems(a: ActuatorConfig, h_s: float) -> list[Problem]:
    """Return the problems of one actuator section (fields relative to ``actuator``)."""
    out: list[Problem] = []
    apply_foot = a.p_rs_apply_bar - a.dp_rs_apply_bar
    release_foot = a.p_rs_release_bar - a.dp_rs_release_bar
    if a.p_rs_release_bar > a.p_rs_apply_bar:
        out.append(
            (
                "p_rs_release_bar",
                f"{a.p_rs_release_bar} bar exceeds p_rs_apply_bar = {a.p_rs_apply_bar} bar "
                "(piston friction makes the release plateau the lower one)",
            )
        )
    if a.p_base_bar >= apply_foot:
        out.append(
            (
                "p_base_bar",
                f"{a.p_base_bar} bar must lie below the apply plateau's foot "
                f"p_rs_apply_bar - dp_rs_apply_bar = {apply_foot:g} bar",
            )
        )
    if a.p_base_bar > release_foot:
        out.append(
            (
                "dp_rs_release_bar",
                f"the release plateau's foot p_rs_release_bar - dp_rs_release_bar = "
                f"{release_foot:g} bar lies below the base pressure {a.p_base_bar} bar",
            )
        )
    if a.p_rs_apply_bar > a.p_max_bar:
        out.append(("p_rs_apply_bar", f"{a.p_rs_apply_bar} bar exceeds p_max_bar = {a.p_max_bar}"))
    if max(a.valve.pressure_bar) > a.p_max_bar:
        out.append(
            (
                "valve.pressure_bar",
                f"{max(a.valve.pressure_bar)} bar exceeds p_max_bar = {a.p_max_bar} bar",
            )
        )
    if max(a.valve.pressure_bar) < a.p_rs_apply_bar:
        out.append(
            (
                "valve.pressure_bar",
                f"the valve never reaches p_rs_apply_bar = {a.p_rs_apply_bar} bar, "
                "so the actuator could never apply (S3 unreachable)",
            )
        )
    out += _pt2_problems("pre_gap_pt2", a.pre_gap_pt2, h_s)
    out += _pt2_problems("post_gap_pt2", a.post_gap_pt2, h_s)
    return out


def _friction_problems(cfg: BenchConfig) -> list[Problem]:
    out: list[Problem] = []
    f, b, h = cfg.friction, cfg.friction_benchmark, cfg.solver.step_s
    if f.v0_minus_m_s >= f.v0_plus_m_s:
        out.append(
            (
                "friction.v0_minus_m_s",
                f"{f.v0_minus_m_s} m/s must be below v0_plus_m_s = {f.v0_plus_m_s} m/s "
                "(hysteresis v0- < v0+)",
            )
        )
    bound = k_pi_min(b.mass_kg, f.ti_s)
    if f.k_pi_n_s_m < bound:
        out.append(
            (
                "friction.k_pi_n_s_m",
                f"{f.k_pi_n_s_m:g} N*s/m is below the non-oscillation bound "
                f"K_PI_min = 4 m / Ti = {bound:g} N*s/m (m = {b.mass_kg:g} kg, "
                f"Ti = {f.ti_s:g} s)",
            )
        )
    else:
        chk = euler_check(kpki_poles(b.mass_kg, f.k_pi_n_s_m, f.ti_s), h)
        if not chk.no_sign_flip:
            hint = ""
            if f.ti_s > h:
                k_max = b.mass_kg * f.ti_s / (h * (f.ti_s - h))
                hint = f"; h |p| < 1 needs K_PI < m Ti / (h (Ti - h)) = {k_max:g} N*s/m"
            out.append(
                (
                    "friction.k_pi_n_s_m",
                    f"{f.k_pi_n_s_m:g} N*s/m puts a pole beyond explicit Euler's "
                    f"sign-flip limit at h = {h:g} s (h |p| = {max(chk.h_abs_p):.3g}){hint}",
                )
            )
    if b.f_slip_n > b.f_stick_n:
        out.append(
            (
                "friction_benchmark.f_slip_n",
                f"{b.f_slip_n} N exceeds f_stick_n = {b.f_stick_n} N (the peak is at zero slip)",
            )
        )
    v0_min = h * b.f_stick_n / b.mass_kg
    if b.tanh_v0_m_s < v0_min:
        out.append(
            (
                "friction_benchmark.tanh_v0_m_s",
                f"{b.tanh_v0_m_s:g} m/s makes the tanh model oscillate with explicit Euler: "
                f"needs v0 >= h F_stick / m = {v0_min:g} m/s",
            )
        )
    return out


def physics_errors(cfg: BenchConfig) -> list[Problem]:
    """Return every physically impossible or numerically unsound setting of ``cfg``."""
    acts = [(f"actuator.{f}", r) for f, r in actuator_problems(cfg.actuator, cfg.solver.step_s)]
    h, j_out = cfg.solver.step_s, cfg.dynos.output.inertia_kg_m2
    park = [(f"park_lock.{f}", r) for f, r in park_lock_problems(cfg.park_lock, h, j_out)]
    return acts + _friction_problems(cfg) + park + sensors_problems(cfg)
