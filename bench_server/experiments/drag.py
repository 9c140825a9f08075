"""Drag-torque experiment: open-element drag over slip speed, and a bench's drag test.

1. **Drag per open element** over slip speed at each oil temperature: the drag model itself
   (:func:`bench_server.plant.models.losses.drag_torque`) with the oil's viscosity and
   density there (:mod:`bench_server.plant.models.oil`).
2. **The drag test a bench can run** with its drives (input torque-controlled, output
   speed-controlled): per gear, and in neutral with every element open, the input torque set
   to 0 and the output turned at a speed that puts the input at ``input_speed_rad_s``; after
   settling, the output machine's shaft torque is what the transmission's losses take.
   Referred to the input (``-T_out / R``) it is the input torque a speed-controlled input
   machine would measure for the same losses.  The oil is conditioned at each temperature.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.plant.effects import pack_effects
from bench_server.plant.hydraulics import valve_command_for
from bench_server.plant.kernel import BatchBench
from bench_server.plant.models.effects import (
    D_VISC,
    N_COLUMNS,
    N_NU,
    N_RHO,
    N_TOIL,
    X_KAER,
    X_WCRIT,
)
from bench_server.plant.models.losses import drag_torque
from bench_server.plant.models.oil import oil_properties, walther
from bench_server.plant.models.pure import python

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

DRAG = python(drag_torque)
PROPERTIES = python(oil_properties)
WALTHER = python(walther)
SPEEDS = (0.0, 25.0, 50.0, 100.0, 150.0, 200.0, 300.0, 400.0, 600.0)


@dataclass(frozen=True, slots=True)
class DragSetup:
    """The drag test: oil temperatures, input speed, hold pressure, settling time."""

    temperatures_c: tuple[float, ...] = (40.0, 80.0)
    input_speed_rad_s: float = 150.0
    hold_pressure_bar: float = 12.0
    settle_s: float = 1.5
    average_s: float = 0.3


def _at(params: BenchParams, t_c: float) -> BenchParams:
    ef = params.effects
    oil = replace(ef.oil, initial_c=t_c, set_point_c=t_c)
    return replace(params, effects=replace(ef, oil=oil))


def element_drag(params: BenchParams, t_c: float) -> dict[str, list[float]]:
    """Return each element's drag torque (N*m) at the slip speeds :data:`SPEEDS`."""
    p = _at(params, t_c)
    fx, dr, _, mu_t = pack_effects(p)
    env = np.zeros(N_COLUMNS)  # the oil's properties at t_c, by the kernel's own function
    env[N_TOIL] = t_c
    PROPERTIES(fx, mu_t, env)
    rho_nu = env[N_RHO] * env[N_NU] * 1e-6
    out: dict[str, list[float]] = {}
    for k, e in enumerate(p.elements):
        out[e.name] = [
            float(DRAG(dr[k, D_VISC], rho_nu, w, fx[X_WCRIT], fx[X_KAER])) for w in SPEEDS
        ]
    return out


def _test(params: BenchParams, gear: str | None, s: DragSetup) -> dict[str, float]:
    bench = BatchBench(params, 1)
    ratio = float(params.train.gears[gear].ratio) if gear else 1.0
    w_out = s.input_speed_rad_s / ratio if gear else s.input_speed_rad_s / 2.0
    bench.reset(gear, w_out if gear else 0.0, s.hold_pressure_bar)
    nc = round(s.settle_s / params.cycle_s)
    cmd = np.zeros((1, nc, bench.ne))
    if gear:
        ma = valve_command_for(params.elements[0].actuator, s.hold_pressure_bar)
        for k, name in enumerate(bench.element_names):
            if name in params.train.gears[gear].elements:
                cmd[0, :, k] = ma
    ones = np.ones((1, nc), dtype=bool)
    speed = np.full((1, nc), w_out)
    # the rig's measured shaft torque: machine torque less the rotor's inertial torque
    t_out_trace: list[float] = []
    per = round(s.average_s / params.cycle_s)
    bench.run(cmd[:, : nc - per], ones[:, : nc - per], ones[:, : nc - per],
              np.zeros((1, nc - per)), speed[:, : nc - per], record=False)  # fmt: skip
    one = np.zeros((1, 1, bench.ne))
    one[0, 0] = cmd[0, -1]
    w_in: list[float] = []
    for _ in range(per):
        bench.run(one, ones[:, :1], ones[:, :1], np.zeros((1, 1)), speed[:, :1], record=False)
        o = bench.outputs(0)
        t_out_trace.append(o.t_out_nm)
        w_in.append(o.w_in_rad_s)
    t_out = float(np.mean(t_out_trace))
    res = {"output_speed_rad_s": w_out, "input_speed_rad_s": float(np.mean(w_in)),
           "output_torque_nm": t_out}  # fmt: skip
    if gear:
        res["input_torque_equivalent_nm"] = -t_out / ratio
    return res


def run(
    params: BenchParams, setup: DragSetup | None = None
) -> tuple[dict[str, Any], dict[str, NDArray[np.float64]]]:
    """Run the experiment; return the JSON result and the curves for the figure."""
    s = setup or DragSetup()
    curves: dict[str, NDArray[np.float64]] = {}
    temps: dict[str, Any] = {}
    for t_c in s.temperatures_c:
        per = element_drag(params, t_c)
        total = [float(sum(v[i] for v in per.values())) for i in range(len(SPEEDS))]
        p = _at(params, t_c)
        tests: dict[str, Any] = {"N": _test(p, None, s)}
        for g in p.train.gears:
            tests[g] = _test(p, g, s)
        key = f"{t_c:g}"
        temps[key] = {
            "viscosity_mm2_s": WALTHER(t_c, p.effects.oil.walther_a, p.effects.oil.walther_b),
            "element_drag_nm": per,
            "total_drag_nm": total,
            "drag_test": tests,
        }
        for name, v in per.items():
            curves[f"{name} {key} C"] = np.asarray(v)
    keys = [f"{t:g}" for t in s.temperatures_c]
    cold, warm = keys[0], keys[-1]
    result = {
        "setup": {
            "slip_speeds_rad_s": list(SPEEDS),
            "input_speed_rad_s": s.input_speed_rad_s,
            "hold_pressure_bar": s.hold_pressure_bar,
            "settle_s": s.settle_s,
            "average_s": s.average_s,
            "drag_enabled": params.effects.drag.enabled,
            "oil_enabled": params.effects.oil.enabled,
        },
        "temperatures_c": temps,
        "higher_when_cold": all(
            c > w
            for c, w in zip(
                temps[cold]["total_drag_nm"][1:], temps[warm]["total_drag_nm"][1:], strict=True
            )
        ),
    }
    return result, curves
