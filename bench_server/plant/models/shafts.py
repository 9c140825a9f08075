"""Compliant input and output shafts between the dynamometers and the transmission.

Each shaft is a torsional spring-damper; the dyno rotor is then its own inertia::

    T_s = k phi + c (w_dyno - w_shaft)           torque on the transmission shaft
    J_dyno dw_dyno/dt = T_machine - T_s
    dphi/dt = w_dyno - w_shaft

Semi-implicit (symplectic) Euler: the torques come from the state at the step's start
(:func:`shaft_torques`), the rotors and the transmission advance, then the twist integrates
with the *new* speeds (:func:`shaft_twist`), which keeps the undamped spring stable for
``w_n h < 2`` (the configuration check asks for much less).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.effects import (
    N_PHIIN,
    N_PHIOUT,
    N_TSIN,
    N_TSOUT,
    N_WDIN,
    N_WDOUT,
    X_CIN,
    X_COUT,
    X_JDIN,
    X_JDOUT,
    X_KIN,
    X_KOUT,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64


@njit(cache=True, inline="always")
def shaft_torques(
    fx: NDArray[F64], env: NDArray[F64], w_in: float, w_out: float, t_min: float, t_mout: float,
    h: float,
) -> None:  # fmt: skip
    """Shaft torques from the state at the step's start; the dyno rotors advance one step."""
    t_in = fx[X_KIN] * env[N_PHIIN] + fx[X_CIN] * (env[N_WDIN] - w_in)
    t_out = fx[X_KOUT] * env[N_PHIOUT] + fx[X_COUT] * (env[N_WDOUT] - w_out)
    env[N_TSIN], env[N_TSOUT] = t_in, t_out
    env[N_WDIN] += h * (t_min - t_in) / fx[X_JDIN]
    env[N_WDOUT] += h * (t_mout - t_out) / fx[X_JDOUT]


@njit(cache=True, inline="always")
def shaft_twist(env: NDArray[F64], w_in: float, w_out: float, h: float) -> None:
    """Integrate both twists with the new rotor and shaft speeds (the symplectic half)."""
    env[N_PHIIN] += h * (env[N_WDIN] - w_in)
    env[N_PHIOUT] += h * (env[N_WDOUT] - w_out)
