"""Gear efficiency from per-mesh efficiencies: the rolling power of each planetary set.

In a gear, the static torque balance of every shaft with the Willis constraints as
Lagrange multipliers gives each set's sun torque ``T_S,s`` per unit input torque (the
multiplier of the set's row, whose sun coefficient is 1).  The power that rolls through the
set's meshes is the sun torque times the sun's speed relative to the carrier, so with the
carrier-fixed efficiency ``eta_0,s`` of set ``s`` (sun-planet times planet-ring)::

    eta_gear = 1 - sum_s (1 - eta_0,s) |T_S,s (w_S,s - w_C,s)| / (T_in w_in)

A set whose members turn together (every set in the direct gear) rolls no power and costs
nothing, so the direct gear keeps only the spin losses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from bench_server.plant.gearset import GearTrain


def rolling_power(train: GearTrain, gear: str) -> NDArray[np.float64]:
    """Return ``|T_S,s (w_S,s - w_C,s)|`` per set, per unit input torque and speed."""
    g = train.gears[gear]
    n = train.n_shafts
    w = np.array([[float(v) for v in row] for row in train._willis])  # (sets, shafts)
    idx = [train.element_names.index(e) for e in g.elements]
    # unknowns: output torque, the gear's element torques, one multiplier per set
    a = np.zeros((n, 1 + len(idx) + len(w)))
    a[train.i_out, 0] = 1.0
    for j, k in enumerate(idx):
        a[:, 1 + j] = -train.B[k]
    a[:, 1 + len(idx) :] = w.T
    rhs = np.zeros(n)
    rhs[train.i_in] = -1.0
    sol = np.linalg.lstsq(a, rhs, rcond=None)[0]
    sun = sol[1 + len(idx) :]
    speeds = [float(v) for v in g.shaft_speeds]
    out = np.zeros(len(w))
    for s in range(len(w)):
        w_s = speeds[train._member_shaft[f"S{s + 1}"]]
        w_c = speeds[train._member_shaft[f"C{s + 1}"]]
        out[s] = abs(sun[s] * (w_s - w_c))
    return out


def gear_efficiency(train: GearTrain, gear: str, eta0: Sequence[float]) -> float:
    """Return ``eta_gear`` of ``gear`` with the carrier-fixed efficiency ``eta0[s]`` per set."""
    roll = rolling_power(train, gear)
    return float(1.0 - sum((1.0 - e) * r for e, r in zip(eta0, roll, strict=True)))


def efficiency_table(train: GearTrain, eta0: Sequence[float]) -> NDArray[np.float64]:
    """Return ``eta[mask]`` for every set of stuck elements (bit ``k``: element ``k``).

    A mask that holds a gear's elements gets that gear's efficiency, any other mask 1.
    """
    ne = len(train.element_names)
    table = np.ones(1 << ne)
    for name, g in train.gears.items():
        bits = sum(1 << train.element_names.index(e) for e in g.elements)
        table[bits] = gear_efficiency(train, name, eta0)
    return table
