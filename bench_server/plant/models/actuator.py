"""Clutch actuator (paper 2.1): Moore machine S1..S4, gap variable ``s``, blended PT2 pair.

One substep of every element's actuator of one bench is :func:`actuator`; the transition
table, the Moore output and the PT2 element are its helpers in this module.  States are
``0..3`` for S1..S4.  :class:`bench_server.plant.hydraulics.ClutchActuator` wraps the same
functions for one actuator (experiments, unit tests).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.lookup import interp, tables

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.params import ActuatorParams

F64 = np.float64
S1, S2, S3, S4 = range(4)

# columns of ActuatorCoeffs.coef (one row per element)
A_PB, A_A0, A_DPA, A_PRSA, A_PRSD, A_D0, A_DPD, A_TGAP, A_PMAX = range(9)
A_W2PRE, A_DPRE, A_W2POST, A_DPOST = range(9, 13)


# columns of the actuator state av[k, AV_*]: Moore state (S1..S4 as 0.0..3.0), gap
# variable s, pre-gap PT2 (y, dy/dt), post-gap PT2 (y, dy/dt), blended pressure (bar) and
# the last valve target p_set (bar)
AV_STATE, AV_S, AV_PRE, AV_DPRE, AV_POST, AV_DPOST, AV_P, AV_PSET = range(8)
AV_COLUMNS = 8


def actuator_coeffs(acts: list[ActuatorParams]) -> tuple[NDArray[F64], NDArray[F64]]:
    """Pack the actuator parameters of the elements, in order: ``(coef, valve)``.

    ``coef[k, A_*]``: base pressure p_b, apply-plateau foot ``p_rs^a - dp_rs^a`` and height
    ``dp_rs^a``, ``p_rs^a``, ``p_rs^d``, release-plateau foot and height, ``t_gap``,
    ``p_max``, and ``w0^2``, ``2 zeta w0`` of the pre- and post-gap PT2.  ``valve[k, TX]``
    and ``valve[k, TY]`` are element ``k``'s valve table (mA -> bar), padded.
    """
    coef = np.array(
        [
            [
                a.p_base_bar,
                a.p_rs_apply_bar - a.dp_rs_apply_bar,
                a.dp_rs_apply_bar,
                a.p_rs_apply_bar,
                a.p_rs_release_bar,
                a.p_rs_release_bar - a.dp_rs_release_bar,
                a.dp_rs_release_bar,
                a.t_gap_s,
                a.p_max_bar,
                a.pre_gap.omega_rad_s * a.pre_gap.omega_rad_s,
                2.0 * a.pre_gap.damping * a.pre_gap.omega_rad_s,
                a.post_gap.omega_rad_s * a.post_gap.omega_rad_s,
                2.0 * a.post_gap.damping * a.post_gap.omega_rad_s,
            ]
            for a in acts
        ]
    )
    return coef, tables([(a.valve.x, a.valve.y) for a in acts])


@njit(cache=True, inline="always")
def transition(st: int, s: float, p_set: float, c: tuple[float, float, float, float]) -> int:
    """Return the state after at most one transition of paper Table 1.

    ``c = (p_b, p_rs^a - dp_rs^a, p_rs^a, p_rs^d)``.  Evaluated on the state and ``s`` at
    the start of the step and the new ``p_set``; T43 is tried before T42 (both hold at
    ``s >= 1``)::

        T12 S1->S2  p_set >= p_rs^a - dp_rs^a        T34 S3->S4  p_set < p_rs^d
        T23 S2->S3  p_set >= p_rs^a and s >= 1       T43 S4->S3  p_set >= p_rs^a and s >= 1
        T24 S2->S4  p_set <  p_rs^d and s > 0        T42 S4->S2  p_set >= p_rs^a and s > 0
        T21 S2->S1  p_set <= p_b    and s <= 0       T41 S4->S1  p_set <  p_rs^d and s <= 0
    """
    p_b, a0, p_rs_a, p_rs_d = c
    new = st
    if st == S1:
        if p_set >= a0:
            new = S2
    elif st == S2:
        if p_set >= p_rs_a and s >= 1.0:
            new = S3
        elif p_set < p_rs_d and s > 0.0:
            new = S4
        elif p_set <= p_b and s <= 0.0:
            new = S1
    elif st == S3:
        if p_set < p_rs_d:
            new = S4
    elif p_set >= p_rs_a:
        if s >= 1.0:
            new = S3
        elif s > 0.0:
            new = S2
    elif p_set < p_rs_d and s <= 0.0:
        new = S1
    return new


@njit(cache=True, inline="always")
def moore_output(
    st: int, s: float, p_set: float, c: tuple[float, float, float, float, float]
) -> float:
    """Return the Moore output ``p_M`` of state ``st`` (the PT2 pair's target, bar).

    ``c = (p_b, apply foot p_rs^a - dp_rs^a, dp_rs^a, release foot p_rs^d - dp_rs^d,
    dp_rs^d)``.  S1: ``p_b``; S2: ``p_a(s) = p_rs^a - dp_rs^a (1 - s)``; S3: ``p_set``;
    S4: ``p_d(s) = p_rs^d - dp_rs^d (1 - s)`` (each written as foot + height * s).
    """
    p_b, a0, dp_a, d0, dp_d = c
    if st == S1:
        return p_b
    if st == S2:
        return a0 + dp_a * s
    if st == S3:
        return p_set
    return d0 + dp_d * s


@njit(cache=True, inline="always")
def pt2(y: float, dy: float, u: float, w2: float, d: float, h: float) -> tuple[float, float]:
    """One explicit-Euler step of ``y'' = w0^2 (u - y) - 2 zeta w0 y'``; return ``(y, y')``.

    ``w2 = w0^2`` and ``d = 2 zeta w0``.
    """
    ddy = w2 * (u - y) - d * dy
    return y + h * dy, dy + h * ddy


@njit(cache=True, inline="always")
def actuator(
    coef: NDArray[F64],
    valve: NDArray[F64],
    av: NDArray[F64],
    cmd: NDArray[F64],
    pump: bool,
    h: float,
    p_line: float,
    fill_apply: float,
    fill_release: float,
) -> None:
    """Advance every actuator of one bench one step ``h`` with valve commands ``cmd`` (mA).

    ``coef`` and ``valve`` as :func:`actuator_coeffs` packs them; the bench's state ``av[k, AV_*]``.
    Per element, in this order:

    1. ``p_set`` from the valve table (zero without oil supply, ``pump`` off), at most the
       line pressure ``p_line`` (:mod:`.supply`; infinite without the supply effect);
    2. at most one transition of Table 1 (:func:`transition`);
    3. the gap variable integrates in the new state, paper eq. 2 with its derivative:
       ``ds/dt = +f_a/t_gap`` in S2, ``-f_r/t_gap`` in S4, held otherwise, clamped to
       [0, 1]; the fill factors ``f_a``, ``f_r`` are 1 on the ideal bench (viscosity and
       supply slow the fill, :mod:`.oil` and :mod:`.supply`);
    4. the Moore output (zero without supply, at most ``p_line``) drives both PT2 elements
       (:func:`pt2`);
    5. the pressure is their blend (paper eqs. 3-5 as the text means them: the pre-gap PT2
       is fully active at ``s = 0``, the post-gap PT2 at ``s = 1``)::

           p = (1 - s) y_pre + s y_post,   clamped to [0, p_max]
    """
    for k in range(coef.shape[0]):
        p_set = interp(valve, k, cmd[k]) if pump else 0.0
        if p_set > p_line:
            p_set = p_line
        av[k, AV_PSET] = p_set
        s = av[k, AV_S]
        thresholds = (coef[k, A_PB], coef[k, A_A0], coef[k, A_PRSA], coef[k, A_PRSD])
        new = transition(int(av[k, AV_STATE]), s, p_set, thresholds)
        av[k, AV_STATE] = new
        if new == S2:
            s = min(1.0, s + h / coef[k, A_TGAP] * fill_apply)
        elif new == S4:
            s = max(0.0, s - h / coef[k, A_TGAP] * fill_release)
        av[k, AV_S] = s
        if pump:
            levels = (
                coef[k, A_PB], coef[k, A_A0], coef[k, A_DPA], coef[k, A_D0], coef[k, A_DPD],
            )  # fmt: skip
            target = moore_output(new, s, p_set, levels)
            if target > p_line:
                target = p_line
        else:
            target = 0.0
        w2, d = coef[k, A_W2PRE], coef[k, A_DPRE]
        y_pre, dy = pt2(av[k, AV_PRE], av[k, AV_DPRE], target, w2, d, h)
        av[k, AV_PRE], av[k, AV_DPRE] = y_pre, dy
        w2, d = coef[k, A_W2POST], coef[k, A_DPOST]
        y_post, dy = pt2(av[k, AV_POST], av[k, AV_DPOST], target, w2, d, h)
        av[k, AV_POST], av[k, AV_DPOST] = y_post, dy
        pressure = (1.0 - s) * y_pre + s * y_post
        if pressure < 0.0:
            pressure = 0.0
        elif pressure > coef[k, A_PMAX]:
            pressure = coef[k, A_PMAX]
        av[k, AV_P] = pressure
