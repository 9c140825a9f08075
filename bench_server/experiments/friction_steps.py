"""Calibration of v0+ and v0- by force steps (paper Fig. 12), kpki model, no spring.

* **Peak step**: a stuck mass gets a force step to ``F_stick`` at t = 10 ms.  The peak
  relative speed must stay below v0+, otherwise the limit drops to the slip level and the
  mass breaks away.  At exactly the peak the limited friction balances the force, so the mass
  keeps the small speed it reached (it neither accelerates nor returns); a step to
  ``near_peak_fraction * F_stick`` shows the return to zero speed.
* **Zero step**: the contact slides at ``slide_speed_m_s`` under ``F = F_slip`` (the
  integrator at its sliding equilibrium), then the force steps to zero.  It must re-stick
  (pass v0-) without a spurious rise of the friction force above the slip level.
* Sweeps: v0+ at half the measured peak speed (must break away) and several v0-.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.config.convert import benchmark_characteristic, kpki_params
from bench_server.plant.friction import FrictionMode, KpkiFriction

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.params import KpkiParams

T_STEP_S = 0.01
NEAR_PEAK_FRACTION = 0.95
SLIDE_SPEED_M_S = 0.01
V0_MINUS_SWEEP_M_S = (1e-4, 1e-5, 1e-6, 1e-7)


@dataclass(frozen=True, slots=True)
class StepTrace:
    """Trajectory of one step test."""

    t_s: NDArray[np.float64]
    v_m_s: NDArray[np.float64]
    f_fric_n: NDArray[np.float64]
    stick: NDArray[np.bool_]


def _run_step(
    cfg: BenchConfig,
    params: KpkiParams,
    force_before: float,
    force_after: float,
    v_start: float,
    duration_s: float,
) -> StepTrace:
    b, h = cfg.friction_benchmark, cfg.solver.step_s
    fr = KpkiFriction(params, benchmark_characteristic(cfg))
    if v_start != 0.0:
        # bring the element to its sliding equilibrium at a driven, constant speed
        for _ in range(round(0.2 / h)):
            fr.step(v_start, 1.0, h)
    n = round(duration_s / h)
    i_step = round(T_STEP_S / h)
    v = v_start
    vs, fs, st = np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
    for i in range(n):
        u = force_before if i < i_step else force_after
        f = fr.step(v, 1.0, h)
        vs[i], fs[i], st[i] = v, f, fr.mode is FrictionMode.STICK
        v += h * (u - f) / b.mass_kg
    return StepTrace(np.arange(n, dtype=np.float64) * h, vs, fs, st)


def _peak_summary(tr: StepTrace, v0_plus: float) -> dict[str, Any]:
    peak = float(np.abs(tr.v_m_s).max())
    return {
        "peak_speed_m_s": peak,
        "v0_plus_m_s": v0_plus,
        "below_v0_plus": peak < v0_plus,
        "stays_stick_mode": bool(tr.stick.all()),
        "final_speed_m_s": float(abs(tr.v_m_s[-1])),
    }


def _zero_summary(tr: StepTrace, cfg: BenchConfig, v0_minus: float) -> dict[str, Any]:
    h, f_slip = cfg.solver.step_s, cfg.friction_benchmark.f_slip_n
    i_step = round(T_STEP_S / h)
    after = tr.stick[i_step:]
    resticks = bool(after.any())
    i_re = int(np.argmax(after)) if resticks else None
    speed = np.abs(tr.v_m_s[i_step:])
    stopped = speed < 1e-9
    i_stop = int(np.argmax(stopped)) if stopped.any() else len(speed)
    f_before_stop = float(np.abs(tr.f_fric_n[i_step : i_step + i_stop + 1]).max())
    return {
        "v0_minus_m_s": v0_minus,
        "resticks": resticks,
        "restick_time_s": None if i_re is None else i_re * h,
        "stop_time_s": None if i_stop == len(speed) else i_stop * h,
        "max_force_before_stop_n": f_before_stop,
        "spurious_rise": f_before_stop > f_slip * (1.0 + 1e-9),
        "final_speed_m_s": float(speed[-1]),
        "final_force_n": float(abs(tr.f_fric_n[-1])),
    }


def run(cfg: BenchConfig) -> tuple[dict[str, Any], dict[str, StepTrace]]:
    """Run the step tests and the v0 sweeps; return the JSON result and the traces."""
    b = cfg.friction_benchmark
    params = kpki_params(cfg.friction)
    peak = _run_step(cfg, params, 0.0, b.f_stick_n, 0.0, 0.2)
    near = _run_step(cfg, params, 0.0, NEAR_PEAK_FRACTION * b.f_stick_n, 0.0, 0.2)
    zero = _run_step(cfg, params, b.f_slip_n, 0.0, SLIDE_SPEED_M_S, 0.1)
    peak_res = _peak_summary(peak, params.v0_plus)
    low_v0p = replace(
        params,
        v0_plus=peak_res["peak_speed_m_s"] / 2.0,
        v0_minus=min(params.v0_minus, peak_res["peak_speed_m_s"] / 4.0),
    )
    low = _run_step(cfg, low_v0p, 0.0, b.f_stick_n, 0.0, 0.2)
    sweep = []
    for v0m in V0_MINUS_SWEEP_M_S:
        if v0m < params.v0_plus:
            tr = _run_step(
                cfg, replace(params, v0_minus=v0m), b.f_slip_n, 0.0, SLIDE_SPEED_M_S, 0.1
            )
            sweep.append(_zero_summary(tr, cfg, v0m))
    result: dict[str, Any] = {
        "peak_step": {"force_n": b.f_stick_n, **peak_res},
        "near_peak_step": {
            "force_n": NEAR_PEAK_FRACTION * b.f_stick_n,
            **_peak_summary(near, params.v0_plus),
        },
        "zero_step": {
            "slide_speed_m_s": SLIDE_SPEED_M_S,
            **_zero_summary(zero, cfg, params.v0_minus),
        },
        "v0_plus_below_peak": {
            "v0_plus_m_s": low_v0p.v0_plus,
            "breaks_away": not bool(low.stick.all()),
            "final_speed_m_s": float(abs(low.v_m_s[-1])),
        },
        "v0_minus_sweep": sweep,
    }
    return result, {"peak_step": peak, "near_peak_step": near, "zero_step": zero}
