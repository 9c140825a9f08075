"""Gains of the coupled kpki loop of the shift elements, from the inertia they see.

**Why not one scalar K_PI per element.**  For one contact on inertia ``J`` the loop of paper
Fig. 11 has the poles of ``s^2 + (K/J) s + K/(J Ti)``: real for ``K >= 4 J/Ti``, free of
explicit-Euler sign flipping for about ``K < J/h``.  In the transmission the three engaged
elements are coupled through the gear train: their slips ``y = G_S q`` obey
``dy/dt = -W_S f + d`` with ``W_S = G_S M^-1 G_S^T``, the inverse effective-inertia matrix
of the stuck set ``S``.  With diagonal gains the slip modes are the eigenvalues of
``W_S K``; for this gear set the normalised ``W_S`` has condition numbers from 4.5 (4th gear)
to 62 (1st gear), so one diagonal choice cannot keep every mode real and fast: the slow
mode then needs ``Ti`` of 20-60 ms and the stuck elements slip by several rad/s under a
fast torque change (measured while designing this module).

**What is done instead.**  The stuck elements share one PI loop in the metric of their
effective inertia::

    f_S = K_S y_S + z_S,   dz_S/dt = K_S y_S / Ti,   K_S = (kappa / h) W_S^+

(``W_S^+`` the pseudo-inverse, for dependent sets).  Then ``dy/dt = -(kappa/h) y - W_S z + d``:
every slip mode has exactly the poles of the paper's tuned single contact,
``s^2 + (kappa/h) s + kappa/(h Ti)``, i.e. -550.5 and -5449.5 1/s for ``kappa = 0.6`` and
``Ti = 20 h`` -- in every gear and during shifts, because ``K_S`` is tabulated for every
subset of elements.  ``z`` is the integral *torque*, so a change of the stuck set is
bumpless.  A single stuck element gets ``K = (kappa/h) J_eff`` with
``1/J_eff = g^T M^-1 g``: this is the scalar extended kpki model of
:class:`~bench_server.plant.friction.KpkiFriction`, written with ``z = K x_I``.
Elements that slide, or whose torque would exceed their limit, leave the set and run that
scalar loop with their limit (stick or slip level by the v0+/v0- hysteresis).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.gearset import GearTrain


def inverse_inertia(train: GearTrain, m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``W = g M^-1 g^T`` for all elements (``m`` = reduced inertia incl. dynos)."""
    w: NDArray[np.float64] = train.g @ np.linalg.solve(m, train.g.T)
    return w


def gain_table(w: NDArray[np.float64], kappa: float, h_s: float) -> NDArray[np.float64]:
    """Return ``K[mask]`` (``2^n x n x n``): ``(kappa/h) W_S^+`` embedded for every subset.

    Bit ``k`` of ``mask`` set means element ``k`` is in the stuck set.
    """
    n = w.shape[0]
    table = np.zeros((1 << n, n, n))
    for mask in range(1, 1 << n):
        idx = [k for k in range(n) if mask >> k & 1]
        sub = np.linalg.pinv(w[np.ix_(idx, idx)], rcond=1e-10, hermitian=True)
        table[mask][np.ix_(idx, idx)] = kappa / h_s * sub
    return table


def single_gains(w: NDArray[np.float64], kappa: float, h_s: float) -> NDArray[np.float64]:
    """Return each element's scalar gain ``(kappa/h) J_eff`` with ``1/J_eff = W_kk``."""
    k: NDArray[np.float64] = kappa / h_s / np.diag(w)
    return k


def mode_poles(kappa: float, h_s: float, ti_s: float) -> tuple[complex, complex]:
    """Poles of one slip mode: roots of ``s^2 + (kappa/h) s + kappa/(h Ti)``."""
    a = kappa / h_s
    root = complex(a * a / 4.0 - a / ti_s) ** 0.5
    return (-a / 2.0 + root, -a / 2.0 - root)


def coupled_poles(
    train: GearTrain,
    m: NDArray[np.float64],
    stuck: list[int],
    k_s: NDArray[np.float64],
    ti_s: float,
) -> NDArray[np.complex128]:
    """Eigenvalues of the linear loop of the ``stuck`` elements (limiters inactive).

    States ``[q, z_S]``: ``M dq/dt = -G_S^T (K_S G_S q + z_S)``, ``dz_S/dt = K_S G_S q / Ti``
    with ``K_S`` the ``len(stuck)`` square gain block.  The gear's rigid motion (and any
    motion the set leaves free) gives zero eigenvalues, which are dropped.
    """
    dof, n = train.dof, len(stuck)
    gs = train.g[stuck]
    minv = np.linalg.inv(m)
    a = np.zeros((dof + n, dof + n))
    a[:dof, :dof] = -minv @ gs.T @ k_s @ gs
    a[:dof, dof:] = -minv @ gs.T
    a[dof:, :dof] = k_s @ gs / ti_s
    eig = np.linalg.eigvals(a)
    scale = float(np.max(np.abs(eig)))
    nonzero: NDArray[np.complex128] = eig[np.abs(eig) > 1e-9 * scale]
    return nonzero
