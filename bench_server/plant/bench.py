"""The bench plant: transmission + dynamometers + pump, stepped in fixed substeps.

``step(inputs) -> outputs`` advances one cycle (``cycle_s``, default 1 ms) in substeps of
``h_s`` (0.1 ms) explicit Euler, as in the paper.  Per substep, all from the state at its
start: slips ``y = g q`` and normal forces -> friction torques of the coupled kpki loop
(:mod:`bench_server.plant.gains`) -> machine torques -> actuators advance -> integrate
``M dq/dt = G^T (e_in T_in + e_out T_out) - g^T f``.  The reduced coordinates are the
speeds of the input shaft, the output shaft and two internal shafts; dyno rotor inertias are
added to the input and output shafts.

The equations live once, in :mod:`bench_server.plant.models`; this module holds the
parameters and the precomputed matrices.  :class:`bench_server.plant.kernel.FastBench` and
:class:`~bench_server.plant.kernel.BatchBench` run the compiled models,
:class:`~bench_server.plant.kernel.ReferenceBench` the same functions uncompiled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.dyno import InputDynoParams, OutputDynoParams
from bench_server.plant.effects import EffectsParams
from bench_server.plant.gains import gain_table, inverse_inertia, single_gains
from bench_server.plant.park_lock import ParkLockParams

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.gearset import GearTrain
    from bench_server.plant.shift_element import ShiftElementParams


@dataclass(frozen=True, slots=True)
class FrictionSolverParams:
    """Coupled kpki loop settings (see :mod:`bench_server.plant.gains`)."""

    kappa: float = 0.6
    ti_s: float = 2e-3
    ni: float = 0.9
    v0_plus_rad_s: float = 2.0
    v0_minus_rad_s: float = 0.05


@dataclass(frozen=True)
class BenchParams:
    """Everything the bench plant needs, validated by ``bench_server.config``."""

    train: GearTrain
    elements: tuple[ShiftElementParams, ...]
    input_dyno: InputDynoParams = field(default_factory=InputDynoParams)
    output_dyno: OutputDynoParams = field(default_factory=OutputDynoParams)
    friction: FrictionSolverParams = field(default_factory=FrictionSolverParams)
    h_s: float = 1e-4
    cycle_s: float = 1e-3
    park: ParkLockParams = field(default_factory=ParkLockParams)
    effects: EffectsParams = field(default_factory=EffectsParams)

    def __post_init__(self) -> None:
        """Check that the elements match the gear train and the cycle is whole substeps."""
        names = tuple(e.name for e in self.elements)
        if names != self.train.element_names:
            raise BenchValueError(
                f"elements {names} do not match the gear train's {self.train.element_names}"
            )
        n = self.cycle_s / self.h_s
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise BenchValueError(
                f"cycle_s {self.cycle_s} is not a whole number of substeps {self.h_s}"
            )

    @property
    def substeps(self) -> int:
        """Substeps per cycle."""
        return round(self.cycle_s / self.h_s)


class Matrices:
    """Precomputed matrices of a :class:`BenchParams` (shared by both engines)."""

    def __init__(self, p: BenchParams) -> None:
        """Reduced inertia with dyno rotors, ``M^-1`` columns, gain tables.

        With compliant shafts the dyno rotors are behind the springs, not on the shafts.
        """
        tr = p.train
        extra = {
            tr.spec.input_shaft: p.input_dyno.inertia_kg_m2,
            tr.spec.output_shaft: p.output_dyno.inertia_kg_m2,
        }
        if p.effects.shafts.enabled:
            extra = {}
        self.m: NDArray[np.float64] = tr.reduced_inertia(extra)
        minv = np.linalg.inv(self.m)
        self.g: NDArray[np.float64] = np.ascontiguousarray(tr.g)
        self.a_in: NDArray[np.float64] = minv @ tr.G[tr.i_in]
        self.a_out: NDArray[np.float64] = minv @ tr.G[tr.i_out]
        self.a_el: NDArray[np.float64] = np.ascontiguousarray((minv @ tr.g.T).T)
        w = inverse_inertia(tr, self.m)
        fr = p.friction
        self.k_table: NDArray[np.float64] = gain_table(w, fr.kappa, p.h_s)
        self.k_single: NDArray[np.float64] = single_gains(w, fr.kappa, p.h_s)


def initial_speeds(p: BenchParams, gear: str | None, w_out_rad_s: float) -> NDArray[np.float64]:
    """Reduced coordinates ``q`` at rest-in-gear speed (all zero without a gear)."""
    tr = p.train
    q = np.zeros(tr.dof)
    if gear is not None:
        g = tr.gears[gear]
        w_in = float(g.ratio) * w_out_rad_s
        speeds = [float(v) * w_in for v in g.shaft_speeds]
        q[:] = [speeds[c] for c in tr.coordinates]
    return q
