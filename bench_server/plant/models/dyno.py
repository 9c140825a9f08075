"""Dynamometers: input machine in torque control, output machine in speed control.

Both machines' electrical torque follows its demand through a first-order lag,
``dT/dt = (T_dem - T) / tau_T``, and the demand is limited to ``+-T_max``.

* **Input machine**: ``T_dem = clip(T_set, +-T_max)``, then the proportional speed limiter
  keeps ``|w| <= w_max``: ``-k_lim (w_max + w) <= T_dem <= k_lim (w_max - w)``.
* **Output machine**: PI on ``e = w_set - w`` with the LimPID anti-windup of Modelica
  (``Ni = 0.9``): ``u = kp (e + x)``, ``T_dem = clip(u, +-T_max)``,
  ``dx/dt = (e + (T_dem - u)/(kp Ni)) / Ti``.

Disabled drives demand zero torque (and clear the PI integrator).  Each function returns the
torque the machine applies during the step (its lag's value at the step's start) and
stores it as the measured machine torque.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.dyno import InputDynoParams, OutputDynoParams

F64 = np.float64
NI = 0.9

# entries of the dyno parameter array
DI_TMAX, DI_WMAX, DI_KLIM, DI_TAU = range(4)
DO_TMAX, DO_KP, DO_TI, DO_TAU, DO_NI = range(4, 9)
# columns of the dyno state dyn[b] (the functions get one bench's row): input torque lag,
# output torque lag, output PI integrator, and the torques applied in the last step (the
# measured machine torques)
D_TIN, D_TOUT, D_XOUT, D_TINM, D_TOUTM = range(5)
DYNO_STATES = 5


def dyno_coeffs(di: InputDynoParams, do: OutputDynoParams) -> NDArray[F64]:
    """Pack both machines' parameters into one array indexed by ``DI_*`` and ``DO_*``."""
    return np.array(
        [
            di.torque_max_nm,
            di.speed_max_rad_s,
            di.speed_limiter_nm_s_rad,
            di.torque_time_constant_s,
            do.torque_max_nm,
            do.kp_nm_s_rad,
            do.ti_s,
            do.torque_time_constant_s,
            NI,
        ]
    )


@njit(cache=True, inline="always")
def input_machine(
    dp: NDArray[F64], dyn: NDArray[F64], w: float, en: bool, t_set: float, h: float
) -> float:
    """One step ``h`` of the input machine at shaft speed ``w`` (torque control)."""
    t = dyn[D_TIN]
    if en:
        dem = t_set
        tmax = dp[DI_TMAX]
        dem = tmax if dem > tmax else (-tmax if dem < -tmax else dem)
        hi = dp[DI_KLIM] * (dp[DI_WMAX] - w)
        lo = -dp[DI_KLIM] * (dp[DI_WMAX] + w)
        dem = hi if dem > hi else (lo if dem < lo else dem)
    else:
        dem = 0.0
    dyn[D_TIN] = t + h * (dem - t) / dp[DI_TAU]
    dyn[D_TINM] = t
    return float(t)


@njit(cache=True, inline="always")
def output_machine(
    dp: NDArray[F64], dyn: NDArray[F64], w: float, en: bool, w_set: float, h: float
) -> float:
    """One step ``h`` of the output machine at shaft speed ``w`` (speed PI)."""
    t = dyn[D_TOUT]
    if en:
        e = w_set - w
        u = dp[DO_KP] * (e + dyn[D_XOUT])
        tmax = dp[DO_TMAX]
        dem = tmax if u > tmax else (-tmax if u < -tmax else u)
        dyn[D_XOUT] += h * (e + (dem - u) / (dp[DO_KP] * dp[DO_NI])) / dp[DO_TI]
    else:
        dem = 0.0
        dyn[D_XOUT] = 0.0
    dyn[D_TOUT] = t + h * (dem - t) / dp[DO_TAU]
    dyn[D_TOUTM] = t
    return float(t)
