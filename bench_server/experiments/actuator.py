"""The three actuator scenarios of paper Fig. 5.

* **I** normal activation and release: S1 -> S2 -> S3 -> S4 -> S1.
* **II** re-activation from a residual pressure: the actuator starts in S4 with
  ``s = residual_s`` (a release still under way) and is commanded on again, so S2 starts
  from ``s > 0`` and is shorter than in I.
* **III** activation terminated before the gap is covered: the command drops while in S2,
  so S4 starts from ``s < 1`` and is shorter than in I.

Per scenario: the state sequence, the time spent in S2 and in S4, and per S2/S4 visit its
plateau level (mean pressure) and slope (least-squares line), both over the second half of
the visit so that the PT2 transient at its start is left out.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.config.convert import actuator_params
from bench_server.core.errors import ConfigError
from bench_server.plant.hydraulics import ActuatorState, ClutchActuator, valve_command_for

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.params import ActuatorParams

STATES = (ActuatorState.S1, ActuatorState.S2, ActuatorState.S3, ActuatorState.S4)
T_ON_S = 0.05
T_OFF_S = 1.0
T_OFF_EARLY_FRACTION = 0.5  # scenario III: command drops after this share of t_gap
RESIDUAL_S = 0.5  # scenario II: gap variable at the start


@dataclass(frozen=True, slots=True)
class ActuatorTrace:
    """Trajectory of one scenario."""

    t_s: NDArray[np.float64]
    pressure_bar: NDArray[np.float64]
    s: NDArray[np.float64]
    state: NDArray[np.int8]  # index into STATES
    p_set_bar: NDArray[np.float64]


def command_for(params: ActuatorParams, p_set_bar: float) -> float:
    """Return the valve command for ``p_set_bar``.

    :raises ConfigError: if the valve table cannot produce that pressure.
    """
    try:
        return valve_command_for(params, p_set_bar)
    except ValueError as err:
        raise ConfigError("option --p-set", "actuator.valve", str(err)) from err


def _simulate(
    act: ClutchActuator,
    on_ma: float,
    off_ma: float,
    t_on: float,
    t_off: float,
    t_end: float,
    h: float,
) -> ActuatorTrace:
    n = round(t_end / h)
    p, s, st, ps = np.empty(n), np.empty(n), np.empty(n, dtype=np.int8), np.empty(n)
    index = {state: i for i, state in enumerate(STATES)}
    for i in range(n):
        t = i * h
        cmd = on_ma if t_on <= t < t_off else off_ma
        p[i] = act.step(cmd, h)
        s[i] = act.s
        st[i] = index[act.state]
        ps[i] = act.p_set_bar
    return ActuatorTrace(np.arange(n, dtype=np.float64) * h, p, s, st, ps)


def _visits(tr: ActuatorTrace, state: ActuatorState, h: float) -> list[dict[str, float]]:
    k = STATES.index(state)
    mask = tr.state == k
    edges = np.flatnonzero(np.diff(mask.astype(np.int8))) + 1
    bounds = [0, *edges.tolist(), len(mask)]
    out = []
    for a, b in itertools.pairwise(bounds):
        if not mask[a]:
            continue
        half = a + (b - a) // 2
        t, p = tr.t_s[half:b], tr.pressure_bar[half:b]
        slope = float(np.polyfit(t, p, 1)[0]) if len(t) >= 2 else 0.0
        out.append(
            {
                "start_s": float(tr.t_s[a]),
                "duration_s": (b - a) * h,
                "level_bar": float(p.mean()),
                "slope_bar_s": slope,
            }
        )
    return out


def _summary(tr: ActuatorTrace, h: float) -> dict[str, Any]:
    changes = np.flatnonzero(np.diff(tr.state)) + 1
    seq = [STATES[int(tr.state[0])].value] + [STATES[int(tr.state[i])].value for i in changes]
    s2 = _visits(tr, ActuatorState.S2, h)
    s4 = _visits(tr, ActuatorState.S4, h)
    return {
        "states": seq,
        "time_in_s2_s": float(np.count_nonzero(tr.state == 1) * h),
        "time_in_s4_s": float(np.count_nonzero(tr.state == 3) * h),
        "s2_visits": s2,
        "s4_visits": s4,
        "apply_plateau": s2[-1] if s2 else None,
        "release_plateau": s4[-1] if s4 else None,
        "max_pressure_bar": float(tr.pressure_bar.max()),
    }


def run(
    cfg: BenchConfig, p_set_bar: float = 8.0
) -> tuple[dict[str, Any], dict[str, ActuatorTrace]]:
    """Run scenarios I-III; return the JSON result and the traces for the figures."""
    params = actuator_params(cfg.actuator)
    h = cfg.solver.step_s
    on = command_for(params, p_set_bar)
    off = params.valve.x[0]
    t_gap = params.t_gap_s
    t_end = T_OFF_S + 2.0 * t_gap
    traces: dict[str, ActuatorTrace] = {}

    act = ClutchActuator(params)
    traces["I"] = _simulate(act, on, off, T_ON_S, T_OFF_S, t_end, h)
    act.reset(ActuatorState.S4, RESIDUAL_S)
    traces["II"] = _simulate(act, on, off, T_ON_S, T_OFF_S, t_end, h)
    act.reset()
    t_off_early = T_ON_S + T_OFF_EARLY_FRACTION * t_gap
    traces["III"] = _simulate(act, on, off, T_ON_S, t_off_early, t_off_early + 2.0 * t_gap, h)

    scen = {name: _summary(tr, h) for name, tr in traces.items()}
    result: dict[str, Any] = {
        "setup": {
            "p_set_bar": p_set_bar,
            "valve_command_ma": on,
            "t_gap_s": t_gap,
            "h_s": h,
            "p_rs_apply_bar": params.p_rs_apply_bar,
            "dp_rs_apply_bar": params.dp_rs_apply_bar,
            "p_rs_release_bar": params.p_rs_release_bar,
            "dp_rs_release_bar": params.dp_rs_release_bar,
            "expected_apply_slope_bar_s": params.dp_rs_apply_bar / t_gap,
            "expected_release_slope_bar_s": -params.dp_rs_release_bar / t_gap,
            "residual_s_in_II": RESIDUAL_S,
        },
        "scenarios": scen,
        "checks": {
            "s2_shorter_in_II": scen["II"]["time_in_s2_s"] < scen["I"]["time_in_s2_s"],
            "s4_shorter_in_III": scen["III"]["time_in_s4_s"] < scen["I"]["time_in_s4_s"],
        },
    }
    return result, traces
