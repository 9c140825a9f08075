"""Losses of the transmission: viscous drag of open elements, mesh, spin and pump losses.

**Drag of a shift element** (Petroff, flooded gaps, with the aeration fall-off)::

    T_visc = rho nu y pi N (r_o^4 - r_i^4) / (2 h)       N gaps of clearance h each
    T_drag = T_visc                    for |y| <= w_c
           = T_visc (w_c / |y|)^k      above (the gap aerates)

It acts like the friction torque ``f_k`` of the element (on both its shafts, against the
slip ``y``); ``D_VISC = pi N (r_o^4 - r_i^4) / (2 h)`` is packed per element.

**Mesh, spin and pump losses** act on the input shaft, against its rotation (smoothed over
``|w| < w_eps``, so the loss torque vanishes at rest instead of chattering)::

    T_mesh = (1 - eta_gear) |T_in|                     load-dependent
    T_spin = T_0 + c_spin nu |w_in|                    bearings, seals, churning
    T_pump = D_pump p_line / eta_hm                    the mechanical pump's drive torque

``eta_gear`` is looked up by the set of stuck elements: in a gear, the efficiency the
per-mesh efficiencies give for that gear (:mod:`bench_server.plant.efficiency`); 1 for a set
that is no gear (during shifts, in neutral).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.effects import (
    D_VISC,
    N_NU,
    N_RHO,
    X_CSPIN,
    X_KAER,
    X_PUMP_D,
    X_PUMP_ETA,
    X_TSPIN,
    X_WCRIT,
    X_WEPS,
)
from bench_server.plant.models.friction_columns import FV_F, FV_MODE, FV_Y

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
BAR_PA = 1e5


@njit(cache=True, inline="always")
def drag_torque(visc: float, rho_nu: float, y: float, w_c: float, k: float) -> float:
    """Return the drag torque of one element at slip ``y`` (``rho_nu`` in kg/(m*s))."""
    t = rho_nu * visc * y
    ay = abs(y)
    if ay > w_c:
        t *= w_c / ay if k == 1.0 else (w_c / ay) ** k
    return float(t)


@njit(cache=True, inline="always")
def drag(dr: NDArray[F64], fx: NDArray[F64], env: NDArray[F64], fv: NDArray[F64]) -> None:
    """Add every element's drag torque to its torque ``fv[k, FV_F]``."""
    rho_nu = env[N_RHO] * env[N_NU] * 1e-6
    for k in range(dr.shape[0]):
        fv[k, FV_F] += drag_torque(dr[k, D_VISC], rho_nu, fv[k, FV_Y], fx[X_WCRIT], fx[X_KAER])


@njit(cache=True, inline="always")
def input_losses(
    fx: NDArray[F64],
    eta: NDArray[F64],
    env: NDArray[F64],
    fv: NDArray[F64],
    t_in: float,
    w_in: float,
    p_line: float,
) -> float:
    """Return the mesh + spin + pump loss torque on the input shaft (signed like ``w_in``)."""
    mask = 0
    for k in range(fv.shape[0]):
        if fv[k, FV_MODE] == 0.0:
            mask |= 1 << k
    t = (1.0 - eta[mask]) * abs(t_in)
    t += fx[X_TSPIN] + fx[X_CSPIN] * env[N_NU] * abs(w_in)
    t += fx[X_PUMP_D] * p_line * BAR_PA / fx[X_PUMP_ETA]
    s = w_in / fx[X_WEPS]
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return float(t * s)
