"""Hydraulic supply: mechanical and electric pump, line-pressure regulator, fill flow.

Per substep ``h``, from the input shaft speed ``w_in`` and the actuators' states::

    Q_pump = eta_v D |w_in| + (Q_aux if the electric pump is on)
    Q_dem  = sum over filling actuators (S2) of V_fill,k nu_f / t_gap,k
    phi    = min(1, max(0, Q_pump - G p_fill) / Q_dem)     the fills share the pump's surplus
    p_ss   = min(p_reg, max(0, Q_pump - phi Q_dem) / G),   G = G_leak nu_ref/nu + Q_lube/p_reg
    dp/dt  = (p_ss - p_line) / tau_line

``G`` lumps the laminar leakage (rising as the oil thins) and the lube circuit; ``p_ss`` is
the pressure the remaining flow holds through it, limited by the regulator at ``p_reg``.
A fill needs its apply plateau ``p_fill = max p_rs^a`` of the filling actuators to move the
piston, so the fills only take what the pump delivers beyond holding the line there: a
short supply holds the line at ``p_fill`` and the stroke slows down.
An actuator cannot exceed ``p_line`` and its gap fills at ``phi`` of its nominal speed
(:func:`bench_server.plant.models.actuator.actuator`): with the input at rest and the
electric pump off nothing fills and every pressure falls.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.actuator import A_PRSA, A_TGAP, AV_STATE, S2
from bench_server.plant.models.effects import (
    D_VFILL,
    N_FILL,
    N_NU,
    N_PLINE,
    N_SUPF,
    X_ETAV,
    X_LEAK,
    X_NUREF,
    X_PREG,
    X_PUMP_D,
    X_QAUX,
    X_QLUBE,
    X_TLINE,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64


@njit(cache=True, inline="always")
def supply(
    fx: NDArray[F64],
    dr: NDArray[F64],
    act: NDArray[F64],
    av: NDArray[F64],
    env: NDArray[F64],
    w_in: float,
    pump: bool,
    h: float,
) -> None:
    """Advance the line pressure ``env[N_PLINE]`` one step; write the fill share ``N_SUPF``."""
    q_pump = fx[X_ETAV] * fx[X_PUMP_D] * abs(w_in)
    if pump:
        q_pump += fx[X_QAUX]
    q_dem = 0.0
    p_fill = 0.0
    for k in range(dr.shape[0]):
        if av[k, AV_STATE] == S2:
            q_dem += dr[k, D_VFILL] * env[N_FILL] / act[k, A_TGAP]
            p_fill = max(p_fill, act[k, A_PRSA])
    g = fx[X_LEAK] * fx[X_NUREF] / env[N_NU] + fx[X_QLUBE] / fx[X_PREG]
    phi = 1.0
    surplus = q_pump - g * p_fill
    if q_dem > surplus:
        phi = max(0.0, surplus) / q_dem
    p_ss = (q_pump - phi * q_dem) / g
    if p_ss > fx[X_PREG]:
        p_ss = fx[X_PREG]
    elif p_ss < 0.0:
        p_ss = 0.0
    env[N_PLINE] += h * (p_ss - env[N_PLINE]) / fx[X_TLINE]
    env[N_SUPF] = phi
