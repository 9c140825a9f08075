"""Coupled kpki friction (paper 2.2, Figs. 7 and 8) of all shift elements of one bench.

The extended kpki model treats each contact as a limited PI controller on its slip speed.
With many coupled contacts, the stuck ones form one loop: the demand of contact ``k`` is
``u_k = sum_j K[m, k, j] y_j + z_k`` over the set ``m`` of contacts in STICK mode, where
``K[m]`` is the gain matrix of that set (:mod:`bench_server.plant.gains`) and ``z_k`` the
integrator in torque units.  Per step:

1. hysteresis: STICK -> SLIP when ``|y_k| > v0+``, SLIP -> STICK when ``|y_k| < v0-``;
2. the limit ``F_lim,k = T_cap(mu_k)`` (eq. 6) with ``mu_static`` in STICK and
   ``mu_slip(|y_k|)`` in SLIP;
3. while a stuck contact's ``|u_k|`` exceeds its limit, it leaves the coupled set (its
   demand is then its own ``K_k y_k + z_k``) and the set is solved again;
4. a contact still in the set transmits ``F_k = u_k`` and ``dz_k/dt = (u_k - z_k)/Ti``; any
   other transmits ``F_k = clip(u_k, -F_lim, F_lim)`` with the LimPID anti-windup
   ``dz_k/dt = (K_k y_k + (F_k - u_k)/Ni)/Ti``.

With one contact this is the 1-DOF model of the paper's mass-spring benchmark
(``K = K_PI``, ``z = K_PI x_I``): ``u = K_PI (v + x_I)``, ``F = clip(u)``,
``dx_I/dt = (v + (F - u)/(K_PI Ni))/Ti``; :class:`bench_server.plant.friction.KpkiFriction`
runs this function with one contact.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.friction_columns import (
    FV_F,
    FV_FN,
    FV_LIM,
    FV_MODE,
    FV_U,
    FV_Y,
    FV_Z,
)
from bench_server.plant.models.lookup import interp
from bench_server.plant.models.shift_element import E_GEOM, E_KS, E_MUS, capacity

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
STICK, SLIP = 0, 1

# entries of the loop settings loop[L_*]: integral time Ti, anti-windup Ni, hysteresis v0+, v0-
L_TI, L_NI, L_V0P, L_V0M = range(4)
L_COLUMNS = 4


@njit(cache=True, inline="always")
def kpki(
    el: NDArray[F64],
    mu: NDArray[F64],
    loop: NDArray[F64],
    k_table: NDArray[F64],
    fv: NDArray[F64],
    h: float,
    mu_factor: float,
) -> None:
    """One explicit-Euler step ``h`` of the coupled kpki loop of one bench (see above).

    ``el[k, E_*]`` contact parameters, ``mu[k]`` slip tables, ``loop[L_*]`` settings,
    ``k_table[mask]`` gain matrices; the bench's state and in/outputs ``fv[k, FV_*]``.
    ``mu_factor`` scales both friction levels (the oil temperature's, 1 on the ideal bench).
    """
    ne = el.shape[0]
    ti, ni = loop[L_TI], loop[L_NI]
    v0p, v0m = loop[L_V0P], loop[L_V0M]
    mask = 0
    for k in range(ne):
        speed = abs(fv[k, FV_Y])
        if fv[k, FV_MODE] == STICK and speed > v0p:
            fv[k, FV_MODE] = SLIP
        elif fv[k, FV_MODE] == SLIP and speed < v0m:
            fv[k, FV_MODE] = STICK
        stick = fv[k, FV_MODE] == STICK
        m = (el[k, E_MUS] if stick else interp(mu, k, speed)) * mu_factor
        fv[k, FV_LIM] = capacity(el[k, E_GEOM], m, fv[k, FV_FN])
        if stick:
            mask |= 1 << k
    while mask:
        sat = 0
        for k in range(ne):
            if mask >> k & 1:
                acc = 0.0
                for j in range(ne):
                    if mask >> j & 1:
                        acc += k_table[mask, k, j] * fv[j, FV_Y]
                fv[k, FV_U] = acc + fv[k, FV_Z]
                if abs(fv[k, FV_U]) > fv[k, FV_LIM]:
                    sat |= 1 << k
        if sat == 0:
            break
        mask &= ~sat
    for k in range(ne):
        z = fv[k, FV_Z]
        if mask >> k & 1:
            fv[k, FV_F] = fv[k, FV_U]
            dz = (fv[k, FV_U] - z) / ti
        else:
            ks = el[k, E_KS]
            y = fv[k, FV_Y]
            uk = ks * y + z
            lk = fv[k, FV_LIM]
            fk = lk if uk > lk else (-lk if uk < -lk else uk)
            fv[k, FV_U] = uk
            fv[k, FV_F] = fk
            dz = (ks * y + (fk - uk) / ni) / ti
        fv[k, FV_Z] = z + h * dz
