"""Drive the compiled bench kernel one 0.1 ms substep at a time and read its state.

The kernel is what the server runs (``FastBench``/``BatchBench``); these helpers are the one
place the tests touch its state arrays, so a new kernel layout changes only this module.
An oracle written from the paper (Table 1, eq. 2, eqs. 3-5 as the text means them, PT2
elements by explicit Euler) gives the expected trajectory independently of the kernel; the
reference probe runs the kernel's own functions uncompiled.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from bench_server.plant.kernel import BatchBench, ReferenceBench
from bench_server.plant.lookup import LookupTable
from bench_server.plant.models.actuator import (
    AV_DPOST,
    AV_DPRE,
    AV_P,
    AV_POST,
    AV_PRE,
    AV_S,
    AV_STATE,
)
from bench_server.plant.models.dyno import D_TIN, D_TOUT, D_XOUT
from bench_server.plant.models.friction_columns import FV_FN
from bench_server.plant.params import ActuatorParams, Pt2Params

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

S1, S2, S3, S4 = 0, 1, 2, 3
NAMES = ("S1", "S2", "S3", "S4")

#: dyadic levels, so every threshold is exact in binary; an identity valve (mA = bar)
ACT = ActuatorParams(
    p_base_bar=0.25,
    p_rs_apply_bar=1.5,
    dp_rs_apply_bar=0.25,
    p_rs_release_bar=1.0,
    dp_rs_release_bar=0.25,
    t_gap_s=0.01,
    p_max_bar=16.0,
    pre_gap=Pt2Params(400.0, 0.7),
    post_gap=Pt2Params(150.0, 1.0),
    valve=LookupTable((0.0, 16.0), (0.0, 16.0)),
)
APPLY_FOOT = ACT.p_rs_apply_bar - ACT.dp_rs_apply_bar  # 1.25
EPS = 2.0**-8


def one_substep_params(params: BenchParams, act: ActuatorParams = ACT) -> BenchParams:
    """``params`` with one substep per cycle and every element on actuator ``act``."""
    elements = tuple(replace(e, actuator=act) for e in params.elements)
    return replace(params, elements=elements, cycle_s=params.h_s)


class Probe:
    """One bench on the kernel, stepped substep by substep; element ``k`` is commanded."""

    engine: type[BatchBench] = BatchBench

    def __init__(self, params: BenchParams, k: int) -> None:
        self.bench = self.engine(params, 1) if self.engine is BatchBench else self.engine(params)
        self.k = k
        self.ne = self.bench.ne

    def start(self, state: int, s: float, pressure_bar: float) -> None:
        """Put element ``k``'s actuator in ``state`` at ``s``, both PT2 at rest at the pressure."""
        av, k = self.bench.state.actuator, self.k
        av[0, k, AV_STATE] = state
        av[0, k, AV_S] = s
        av[0, k, AV_PRE], av[0, k, AV_DPRE] = pressure_bar, 0.0
        av[0, k, AV_POST], av[0, k, AV_DPOST] = pressure_bar, 0.0
        av[0, k, AV_P] = pressure_bar

    def step(self, command: float, pump: bool = True) -> tuple[int, float, float, float]:
        """One substep, drives off; return (state, s, pressure, normal force) of element k."""
        b, k = self.bench, self.k
        cmd = np.zeros((1, 1, self.ne))
        cmd[0, 0, k] = command
        off = np.zeros((1, 1), dtype=np.bool_)
        b.run(cmd, np.full((1, 1), pump), off, np.zeros((1, 1)), np.zeros((1, 1)), record=False)
        av, fv = b.state.actuator, b.state.friction
        return (
            int(av[0, k, AV_STATE]),
            float(av[0, k, AV_S]),
            float(av[0, k, AV_P]),
            float(fv[0, k, FV_FN]),
        )

    def trace(self, schedule: list[tuple[float, int]], pump: bool = True) -> list[tuple]:
        """Run ``(command, substeps)`` segments; return the per-substep states."""
        return [self.step(c, pump) for c, n in schedule for _ in range(n)]


class ReferenceProbe(Probe):
    """The same probe on :class:`ReferenceBench` (the kernel's functions, uncompiled)."""

    engine = ReferenceBench


#: both engines the plant has; the server runs the kernel
PROBES = {"kernel": Probe, "reference": ReferenceProbe}


# paper Table 1: (name, from, to, condition on p_set, condition on s); T43 before T42
TABLE1 = (
    ("T12", S1, S2, lambda p, a: p >= a.p_rs_apply_bar - a.dp_rs_apply_bar, lambda s: True),
    ("T21", S2, S1, lambda p, a: p <= a.p_base_bar, lambda s: s <= 0.0),
    ("T23", S2, S3, lambda p, a: p >= a.p_rs_apply_bar, lambda s: s >= 1.0),
    ("T24", S2, S4, lambda p, a: p < a.p_rs_release_bar, lambda s: s > 0.0),
    ("T34", S3, S4, lambda p, a: p < a.p_rs_release_bar, lambda s: True),
    ("T41", S4, S1, lambda p, a: p < a.p_rs_release_bar, lambda s: s <= 0.0),
    ("T43", S4, S3, lambda p, a: p >= a.p_rs_apply_bar, lambda s: s >= 1.0),
    ("T42", S4, S2, lambda p, a: p >= a.p_rs_apply_bar, lambda s: s > 0.0),
)


@dataclass
class Oracle:
    """The actuator from the paper's text, one explicit-Euler step at a time."""

    a: ActuatorParams = ACT
    h: float = 1e-4
    state: int = S1
    s: float = 0.0
    pre: list[float] = field(default_factory=lambda: [ACT.p_base_bar, 0.0])
    post: list[float] = field(default_factory=lambda: [ACT.p_base_bar, 0.0])
    fired: list[tuple[int, str]] = field(default_factory=list)
    n: int = 0

    def start(self, state: int, s: float, pressure_bar: float) -> None:
        self.state, self.s = state, s
        self.pre, self.post = [pressure_bar, 0.0], [pressure_bar, 0.0]

    def moore(self, p_set: float) -> float:
        a, s = self.a, self.s
        return {
            S1: a.p_base_bar,
            S2: a.p_rs_apply_bar - a.dp_rs_apply_bar * (1.0 - s),
            S3: p_set,
            S4: a.p_rs_release_bar - a.dp_rs_release_bar * (1.0 - s),
        }[self.state]

    @staticmethod
    def _pt2(x: list[float], w: Pt2Params, u: float, h: float) -> float:
        ddy = w.omega_rad_s**2 * (u - x[0]) - 2.0 * w.damping * w.omega_rad_s * x[1]
        x[0], x[1] = x[0] + h * x[1], x[1] + h * ddy
        return x[0]

    def step(self, command: float, pump: bool = True) -> tuple[int, float, float]:
        a, h = self.a, self.h
        p_set = command if pump else 0.0  # identity valve
        for name, frm, to, on_p, on_s in TABLE1:
            if self.state == frm and on_p(p_set, a) and on_s(self.s):
                self.state = to
                self.fired.append((self.n, name))
                break
        if self.state == S2:  # eq. 2, ds/dt = +1/t_gap, clamped to [0, 1]
            self.s = min(1.0, self.s + h / a.t_gap_s)
        elif self.state == S4:
            self.s = max(0.0, self.s - h / a.t_gap_s)
        target = self.moore(p_set) if pump else 0.0
        y1 = self._pt2(self.pre, a.pre_gap, target, h)
        y2 = self._pt2(self.post, a.post_gap, target, h)
        p = (1.0 - self.s) * y1 + self.s * y2  # pre-gap PT2 at s = 0, post-gap at s = 1
        self.n += 1
        return self.state, self.s, min(max(p, 0.0), a.p_max_bar)

    def trace(self, schedule: list[tuple[float, int]], pump: bool = True) -> list[tuple]:
        return [self.step(c, pump) for c, n in schedule for _ in range(n)]


def dyno_substep(
    params: BenchParams,
    w_in: float,
    w_out: float,
    state: tuple[float, float, float],
    enabled: bool,
    torque_set_nm: float,
    speed_set_rad_s: float,
    engine: str = "kernel",
) -> tuple[float, float, float, float, float]:
    """One substep of both machines from ``state`` = (T_in, T_out, PI integrator).

    All elements open.  Returns (T_in, T_out, integrator, T_in applied, T_out applied).
    ``engine="reference"`` steps the reference engine (the same functions, uncompiled).
    """
    b = BatchBench(params, 1) if engine == "kernel" else ReferenceBench(params)
    b.state.q[0, :] = 0.0
    b.state.q[0, 0], b.state.q[0, 1] = w_in, w_out
    b.state.dyno[0, [D_TIN, D_TOUT, D_XOUT]] = state
    one = np.ones((1, 1))
    b.run(
        np.zeros((1, 1, b.ne)),
        np.ones((1, 1), dtype=np.bool_),
        np.full((1, 1), enabled),
        one * torque_set_nm,
        one * speed_set_rad_s,
        record=False,
    )
    return tuple(float(v) for v in b.state.dyno[0])  # type: ignore[return-value]
