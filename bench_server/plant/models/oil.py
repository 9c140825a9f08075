"""Oil temperature, viscosity and density: a lumped sump with the bench's oil conditioning.

Once per cycle ``dt`` (the thermal time constants are minutes)::

    C_oil dT/dt = P_loss - P_cond,   P_cond = clip(k_c (T - T_set), -P_heat, +P_cool)

``P_loss`` is everything the plant dissipated during the cycle (friction and drag of the
elements, mesh, spin and pump losses), ``P_cond`` what the bench's heater/cooler takes out
(negative: heat put in).  Viscosity by the Walther equation (ASTM D341), density linear::

    log10(log10(nu + 0.7)) = A - B log10(T + 273.15)      nu in mm^2/s
    rho = rho_40 - d_rho (T - 40)                          kg/m^3

From them, with the oil effect on, the gap of an actuator fills at ``(nu_ref / nu)^n`` of its
nominal speed (``t_gap`` holds at the reference temperature) and the friction coefficients
scale by the table ``mu_t(T)`` (the temperature factor of the friction characteristic).
"""

from __future__ import annotations

from math import log10
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.models.effects import (
    N_EFRIC,
    N_EMESH,
    N_FILL,
    N_MUF,
    N_NU,
    N_PCOND,
    N_PFRIC,
    N_PMESH,
    N_RHO,
    N_TOIL,
    X_COIL,
    X_DRHO,
    X_KCOND,
    X_NFILL,
    X_NUREF,
    X_ON_MU,
    X_ON_OIL,
    X_PCOOL,
    X_PHEAT,
    X_RHO40,
    X_TREF,
    X_TSET,
    X_WA,
    X_WB,
)
from bench_server.plant.models.lookup import interp

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
KELVIN = 273.15


@njit(cache=True)
def walther(t_c: float, a: float, b: float) -> float:
    """Return the kinematic viscosity (mm^2/s) at ``t_c`` (degC), Walther constants ``a, b``."""
    return float(10.0 ** (10.0 ** (a - b * log10(t_c + KELVIN))) - 0.7)


@njit(cache=True, inline="always")
def oil_properties(fx: NDArray[F64], mu_t: NDArray[F64], env: NDArray[F64]) -> None:
    """Write viscosity, density, fill-speed and friction factors of the present temperature.

    With the oil effect off they are those of the reference temperature (factors 1).
    """
    t = env[N_TOIL] if fx[X_ON_OIL] != 0.0 else fx[X_TREF]
    nu = walther(t, fx[X_WA], fx[X_WB])
    env[N_NU] = nu
    env[N_RHO] = fx[X_RHO40] - fx[X_DRHO] * (t - 40.0)
    env[N_FILL] = (fx[X_NUREF] / nu) ** fx[X_NFILL] if fx[X_ON_OIL] != 0.0 else 1.0
    env[N_MUF] = interp(mu_t, 0, t) if fx[X_ON_MU] != 0.0 else 1.0


@njit(cache=True, inline="always")
def oil_temperature(fx: NDArray[F64], env: NDArray[F64], dt: float) -> None:
    """Advance the sump temperature one cycle ``dt`` with the cycle's loss energies.

    Stores the cycle's mean powers (``N_PFRIC``, ``N_PMESH``, ``N_PCOND``) and clears the
    energy accumulators.
    """
    p_fric = env[N_EFRIC] / dt
    p_mesh = env[N_EMESH] / dt
    cond = fx[X_KCOND] * (env[N_TOIL] - fx[X_TSET])
    if cond > fx[X_PCOOL]:
        cond = fx[X_PCOOL]
    elif cond < -fx[X_PHEAT]:
        cond = -fx[X_PHEAT]
    env[N_TOIL] += dt * (p_fric + p_mesh - cond) / fx[X_COIL]
    env[N_PFRIC], env[N_PMESH], env[N_PCOND] = p_fric, p_mesh, cond
    env[N_EFRIC] = 0.0
    env[N_EMESH] = 0.0
