"""Shift element (paper 2.1/2.2): normal force on the disc pack and torque capacity (eq. 6).

The return spring holds the plunger back with the force ``A p_rs^a`` that defines the apply
plateau, so only the pressure beyond it presses the discs::

    F_N = F_drag + A max(0, p - p_rs^a) 1e5     once the gap is covered (s >= 1, S3 or S4)
    F_N = F_drag                                 while the plunger is in the gap
    T_cap = N (r_i + r_a)/2 mu F_N               (eq. 6; ``geometry = N (r_i + r_a)/2``)

``F_drag`` is the small normal force of an open element that gives its drag torque.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.actuator import A_PRSA, AV_P, AV_S, AV_STATE, S3
from bench_server.plant.models.friction_columns import FV_FN

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
BAR_PA = 1e5

# columns of the element parameters el[k, E_*]: geometry N (r_i + r_a)/2, mu_static, piston
# area, F_drag, and the element's own kpki gain (the diagonal of the coupled loop, see
# plant/gains.py); mu_slip(|w_rel|) of element k is the table mu[k] (models/lookup.py)
E_GEOM, E_MUS, E_AREA, E_FDRAG, E_KS = range(5)
E_COLUMNS = 5


@njit(cache=True, inline="always")
def normal_force(
    f_drag: float, area_m2: float, p_rs_apply: float, covered: bool, pressure: float
) -> float:
    """Return ``F_N`` (N) of one element at ``pressure`` (bar); see the module docstring."""
    excess = pressure - p_rs_apply
    if covered and excess > 0.0:
        return f_drag + area_m2 * excess * BAR_PA
    return f_drag


@njit(cache=True, inline="always")
def capacity(geometry_m: float, mu: float, f_normal: float) -> float:
    """Return the torque capacity ``T_cap = N (r_i + r_a)/2 mu F_N`` of paper eq. 6."""
    return geometry_m * mu * f_normal


@njit(cache=True, inline="always")
def normal_forces(el: NDArray[F64], coef: NDArray[F64], av: NDArray[F64], fv: NDArray[F64]) -> None:
    """Write ``fv[k, FV_FN]``, every element's normal force from its actuator state.

    ``el[k, E_*]`` element parameters, ``coef`` actuator parameters, ``av`` actuator state.
    """
    for k in range(el.shape[0]):
        covered = av[k, AV_S] >= 1.0 or av[k, AV_STATE] >= S3
        fv[k, FV_FN] = normal_force(
            el[k, E_FDRAG], el[k, E_AREA], coef[k, A_PRSA], covered, av[k, AV_P]
        )
