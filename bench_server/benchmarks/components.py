"""Nanoseconds per step of single plant components (median of repeated runs).

Each run steps one component ``steps`` times with inputs that keep it busy (the actuator
cycles through apply and release; the friction elements alternate sticking and slipping) and
is timed with ``time.perf_counter_ns``.  The median over ``repeat`` runs is reported.
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import BenchValueError
from bench_server.plant.friction import EventFriction, KpkiFriction, TanhFriction
from bench_server.plant.hydraulics import ClutchActuator
from bench_server.plant.lookup import LookupTable
from bench_server.plant.params import ActuatorParams, FrictionCharacteristic, KpkiParams

if TYPE_CHECKING:
    from collections.abc import Callable

H_S = 1e-4


def _actuator_run(steps: int) -> Callable[[], None]:
    act = ClutchActuator(ActuatorParams())
    period = 8000  # 0.8 s at 1e-4: a full apply/release cycle
    cmds = [500.0 if (i % period) < period // 2 else 0.0 for i in range(steps)]

    def run() -> None:
        step = act.step
        for c in cmds:
            step(c, H_S)

    return run


def _friction_run(kind: str, steps: int) -> Callable[[], None]:
    char = FrictionCharacteristic(0.25, LookupTable.constant(0.2))
    speeds = [(1e-2 if (i // 500) % 2 else 1e-7) for i in range(steps)]
    if kind == "kpki":
        kp = KpkiFriction(KpkiParams(), char)

        def run_kpki() -> None:
            step = kp.step
            for v in speeds:
                step(v, 1.0, H_S)

        return run_kpki
    if kind == "tanh":
        th = TanhFriction(2.5e-4, char)

        def run_tanh() -> None:
            step = th.step
            for v in speeds:
                step(v, 1.0, H_S)

        return run_tanh
    ev = EventFriction(char)
    # break away under 0.3 N, re-stick at the sign change, hold under 0.1 N
    loads = [(0.3, v) if v > 1e-3 else (0.1, -v) for v in speeds]

    def run_event() -> None:
        step = ev.step
        for f_applied, v in loads:
            step(v, 1.0, f_applied, H_S)

    return run_event


def _time(fn: Callable[[], None], steps: int, repeat: int) -> dict[str, float]:
    fn()  # warm-up
    per_step = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        per_step.append((time.perf_counter_ns() - t0) / steps)
    return {
        "median_ns_per_step": statistics.median(per_step),
        "min_ns_per_step": min(per_step),
        "max_ns_per_step": max(per_step),
    }


def run(steps: int = 100_000, repeat: int = 7) -> dict[str, Any]:
    """Time each component; return a JSON-able dict."""
    if steps <= 0 or repeat <= 0:
        raise BenchValueError("steps and repeat must be positive")
    comps = {
        "actuator": _actuator_run(steps),
        "kpki_friction": _friction_run("kpki", steps),
        "tanh_friction": _friction_run("tanh", steps),
        "event_friction": _friction_run("event", steps),
    }
    results = {name: _time(fn, steps, repeat) for name, fn in comps.items()}
    h_ns = H_S * 1e9
    return {
        "steps": steps,
        "repeat": repeat,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "components": results,
        "real_time_factor_one_element": {
            name: h_ns / r["median_ns_per_step"] for name, r in results.items()
        },
    }
