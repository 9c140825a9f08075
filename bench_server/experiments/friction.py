"""Haessig-Friedland mass-spring stick-slip benchmark (paper Figs. 9 and 10).

A mass ``m`` on a friction contact is pulled through a spring ``c`` whose free end moves at
``v_d``.  Explicit Euler at step ``h``::

    F_c = c (x_d - x);  F = friction(v, ...);  x += h v;  v += h (F_c - F)/m;  x_d += h v_d

Figures of merit per model (all from the trajectory, the same rule for every model):

* a *rest phase* starts when ``|v|`` falls below ``v_d / 2`` after a slip (or at t = 0) and
  ends when it rises above again; the *stick window* is the rest phase from ``settle_s``
  after its start up to the first instant the friction force reaches its maximum of that
  phase (the break-away);
* ``max_stick_speed_m_s``: the largest ``|v|`` in any stick window;
* ``breakaway_force_n``: mean of the friction-force maxima of the complete rest phases;
* ``slip_force_n``: median ``|F|`` while ``|v| >= v_d / 2``;
* ``stick_slip_period_s``: mean time between successive break-aways.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.config.convert import benchmark_characteristic, kpki_params
from bench_server.core.errors import BenchValueError
from bench_server.plant.friction import EventFriction, KpkiFriction, TanhFriction
from bench_server.plant.poles import euler_check, k_pi_min, kpki_poles

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig

MODELS = ("kpki", "tanh", "event")

#: friction(v, f_spring, h) -> force
FrictionFn = Callable[[float, float, float], float]


@dataclass(frozen=True, slots=True)
class Trace:
    """Sampled trajectory of one run (one sample per solver step)."""

    t_s: NDArray[np.float64]
    v_m_s: NDArray[np.float64]
    f_fric_n: NDArray[np.float64]
    f_spring_n: NDArray[np.float64]


def _friction_fn(model: str, cfg: BenchConfig) -> FrictionFn:
    char = benchmark_characteristic(cfg)
    if model == "kpki":
        kp = KpkiFriction(kpki_params(cfg.friction), char)
        return lambda v, _fc, h: kp.step(v, 1.0, h)
    if model == "tanh":
        th = TanhFriction(cfg.friction_benchmark.tanh_v0_m_s, char)
        return lambda v, _fc, h: th.step(v, 1.0, h)
    if model == "event":
        ev = EventFriction(char)
        return lambda v, fc, h: ev.step(v, 1.0, fc, h)
    raise BenchValueError(f"unknown friction model {model!r}; choose from {', '.join(MODELS)}")


def simulate(model: str, cfg: BenchConfig) -> Trace:
    """Run the mass-spring benchmark with one friction model."""
    b, h = cfg.friction_benchmark, cfg.solver.step_s
    fric = _friction_fn(model, cfg)
    n = round(b.duration_s / h)
    v_out = np.empty(n)
    f_out = np.empty(n)
    fc_out = np.empty(n)
    m, c, vd = b.mass_kg, b.spring_n_m, b.drive_speed_m_s
    x = v = xd = 0.0
    for i in range(n):
        fc = c * (xd - x)
        f = fric(v, fc, h)
        v_out[i] = v
        f_out[i] = f
        fc_out[i] = fc
        x += h * v
        v += h * (fc - f) / m
        xd += h * vd
    return Trace(np.arange(n, dtype=np.float64) * h, v_out, f_out, fc_out)


def _rest_phases(rest: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Return ``[start, stop)`` index ranges of the complete rest phases (followed by a slip)."""
    edges = np.flatnonzero(np.diff(rest.astype(np.int8))) + 1
    bounds = [0, *edges.tolist(), len(rest)]
    return [(a, b) for a, b in itertools.pairwise(bounds) if rest[a] and b < len(rest)]


def metrics(trace: Trace, cfg: BenchConfig) -> dict[str, Any]:
    """Compute the figures of merit of one trace (see the module docstring)."""
    b, h = cfg.friction_benchmark, cfg.solver.step_s
    v_th = b.drive_speed_m_s / 2.0
    speed = np.abs(trace.v_m_s)
    force = np.abs(trace.f_fric_n)
    rest = speed < v_th
    settle = round(b.settle_s / h)
    peaks: list[float] = []
    t_break: list[float] = []
    max_stick = 0.0
    for a, stop in _rest_phases(rest):
        k = a + int(np.argmax(force[a:stop]))
        peaks.append(float(force[k]))
        t_break.append(float(trace.t_s[k]))
        if k >= a + settle:
            max_stick = max(max_stick, float(speed[a + settle : k + 1].max()))
    sliding = force[~rest]
    return {
        "max_stick_speed_m_s": max_stick,
        "breakaway_force_n": float(np.mean(peaks)) if peaks else None,
        "slip_force_n": float(np.median(sliding)) if sliding.size else None,
        "stick_slip_period_s": float(np.mean(np.diff(t_break))) if len(t_break) > 1 else None,
        "cycles": len(peaks),
    }


def run(cfg: BenchConfig) -> tuple[dict[str, Any], dict[str, Trace]]:
    """Run all three models; return the JSON result and the traces for the figures."""
    b, f, h = cfg.friction_benchmark, cfg.friction, cfg.solver.step_s
    traces = {name: simulate(name, cfg) for name in MODELS}
    poles = kpki_poles(b.mass_kg, f.k_pi_n_s_m, f.ti_s)
    chk = euler_check(poles, h)
    result: dict[str, Any] = {
        "setup": {
            "mass_kg": b.mass_kg,
            "spring_n_m": b.spring_n_m,
            "drive_speed_m_s": b.drive_speed_m_s,
            "f_stick_n": b.f_stick_n,
            "f_slip_n": b.f_slip_n,
            "h_s": h,
            "duration_s": b.duration_s,
            "k_pi_n_s_m": f.k_pi_n_s_m,
            "ti_s": f.ti_s,
            "v0_plus_m_s": f.v0_plus_m_s,
            "v0_minus_m_s": f.v0_minus_m_s,
            "tanh_v0_m_s": b.tanh_v0_m_s,
        },
        "models": {name: metrics(tr, cfg) for name, tr in traces.items()},
        "poles_per_s": [p.real if p.imag == 0 else [p.real, p.imag] for p in poles],
        "k_pi_min": k_pi_min(b.mass_kg, f.ti_s),
        "euler": {
            "h_abs_p": list(chk.h_abs_p),
            "stable": chk.stable,
            "no_sign_flip": chk.no_sign_flip,
        },
        "ramp_tracking_error_m_s": b.spring_n_m * b.drive_speed_m_s * f.ti_s / f.k_pi_n_s_m,
    }
    return result, traces
