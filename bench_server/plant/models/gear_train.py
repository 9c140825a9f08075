"""Reduced dynamics of the gear train with both dyno rotors (explicit Euler).

The reduced coordinates ``q`` are the speeds of the input shaft, the output shaft and the
internal shafts; ``G`` maps them to every shaft and ``g`` to the element slips ``y = g q``.
With the reduced inertia ``M`` (dyno rotors added to the input and output shafts)::

    M dq/dt = G^T (e_in T_in + e_out T_out) - g^T f

is stepped as ``dq/dt = a_in T_in + a_out T_out - sum_k a_el[k] f_k`` with the columns of
``M^-1`` precomputed (:class:`bench_server.plant.bench.Matrices`) and stacked by
:func:`acceleration_map`.  The friction loss is ``P = sum_k f_k y_k`` at the step's start.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.friction_columns import FV_F, FV_Y

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64


# rows of the acceleration map a[M_*]: per unit input torque, per unit output torque, then
# per unit torque of element k (row M_EL + k); columns of the meter state: loss (W), time (s)
M_IN, M_OUT, M_EL = 0, 1, 2
T_LOSS, T_TIME = 0, 1


def acceleration_map(a_in: NDArray[F64], a_out: NDArray[F64], a_el: NDArray[F64]) -> NDArray[F64]:
    """Stack the columns of ``M^-1`` per torque into the rows ``a[M_*]``."""
    return np.ascontiguousarray(np.vstack([a_in, a_out, a_el]))


@njit(cache=True, inline="always")
def gear_train(
    g: NDArray[F64],
    a: NDArray[F64],
    q: NDArray[F64],
    qdot: NDArray[F64],
    meter: NDArray[F64],
    fv: NDArray[F64],
    t_in: float,
    t_out: float,
    h: float,
) -> None:
    """One step ``h`` of one bench: ``q += h dq/dt`` (see the module docstring).

    Under the machine torques and the element torques ``fv[k, FV_F]``; the loss at the
    step's start, then the new slips ``fv[k, FV_Y] = g q``.
    """
    dof = q.shape[0]
    ne = g.shape[0]
    for j in range(dof):
        acc = a[M_IN, j] * t_in + a[M_OUT, j] * t_out
        for k in range(ne):
            acc -= a[M_EL + k, j] * fv[k, FV_F]
        qdot[j] = acc
    lw = 0.0
    for k in range(ne):
        lw += fv[k, FV_F] * fv[k, FV_Y]
    meter[T_LOSS] = lw
    for j in range(dof):
        q[j] += h * qdot[j]
    meter[T_TIME] += h
    for k in range(ne):
        acc = 0.0
        for j in range(dof):
            acc += g[k, j] * q[j]
        fv[k, FV_Y] = acc


@njit(cache=True)
def slips(q: NDArray[F64], g: NDArray[F64], y: NDArray[F64]) -> None:
    """``y[b] = g q[b]`` summed in the kernel's order (a BLAS product rounds differently)."""
    for b in range(q.shape[0]):
        for k in range(g.shape[0]):
            acc = 0.0
            for j in range(g.shape[1]):
                acc += g[k, j] * q[b, j]
            y[b, k] = acc


@njit(cache=True)
def kinetic(q: NDArray[F64], m: NDArray[F64], e: NDArray[F64]) -> None:
    """``e[b] = q[b] M q[b] / 2`` summed in a fixed order (independent of the batch size)."""
    for b in range(q.shape[0]):
        acc = 0.0
        for i in range(m.shape[0]):
            row = 0.0
            for j in range(m.shape[1]):
                row += m[i, j] * q[b, j]
            acc += q[b, i] * row
        e[b] = 0.5 * acc
