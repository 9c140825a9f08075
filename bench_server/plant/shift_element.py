"""Shift element: hydraulic actuator -> normal force on the disc pack -> torque capacity.

Normal force on the disc pack (paper 2.1/2.2)::

    F_N = F_drag + A * max(0, p - p_rs^a) * 1e5     once the gap is covered
    F_N = F_drag                                     while the plunger is in the gap

The return spring holds the plunger back with the force ``A p_rs^a`` that defines the apply
plateau, so only the pressure beyond it presses the discs; "gap covered" means ``s >= 1`` or
the actuator in S3/S4 (in S4 the plunger still presses until the pressure falls below the
plateau).  ``F_drag`` is the small normal force of an open element (paper 2.2, last
paragraph), sized so that the drag torque of the slipping open element is
``drag_torque_nm``.  The capacity is eq. 6 with the element's geometry and ``mu(|w_rel|)``;
the friction torque itself comes from the coupled kpki loop (:mod:`bench_server.plant.gains`).

Without oil supply (pump inactive) the actuator gets no pressure: its target is zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bench_server.plant.hydraulics import ClutchActuator
from bench_server.plant.models.friction_columns import FV_COLUMNS, FV_FN
from bench_server.plant.models.shift_element import (
    BAR_PA,
    E_AREA,
    E_COLUMNS,
    E_FDRAG,
    E_GEOM,
    E_MUS,
    capacity,
    normal_force,
    normal_forces,
)

if TYPE_CHECKING:
    from bench_server.plant.lookup import LookupTable
    from bench_server.plant.params import ActuatorParams

__all__ = ["BAR_PA", "ShiftElement", "ShiftElementParams"]


@dataclass(frozen=True, slots=True)
class ShiftElementParams:
    """One clutch or brake.

    :param name: element name (e.g. ``K81``).
    :param actuator: its hydraulic actuator.
    :param piston_area_m2: piston area A.
    :param n_surfaces: friction surfaces N.
    :param r_inner_m: inner lining radius r_i.
    :param r_outer_m: outer lining radius r_a.
    :param mu_static: coefficient at zero slip (stick level).
    :param mu_slip: slip coefficient over ``|w_rel|`` (rad/s).
    :param drag_torque_nm: drag torque of the open, slipping element.

    The friction loop's gains are not per element: the engaged elements share the coupled
    loop of :mod:`bench_server.plant.gains`.
    """

    name: str
    actuator: ActuatorParams
    piston_area_m2: float
    n_surfaces: int
    r_inner_m: float
    r_outer_m: float
    mu_static: float
    mu_slip: LookupTable
    drag_torque_nm: float

    @property
    def geometry_m(self) -> float:
        """``N (r_i + r_a) / 2`` of eq. 6."""
        return self.n_surfaces * (self.r_inner_m + self.r_outer_m) / 2.0

    @property
    def f_drag_n(self) -> float:
        """Normal force of the open element that gives its drag torque when slipping."""
        return self.drag_torque_nm / (self.geometry_m * self.mu_slip(0.0))

    def capacity_nm(self, pressure_bar: float) -> float:
        """Return the static torque capacity at a pressure, gap covered (the kernel's eq. 6)."""
        p_rs = self.actuator.p_rs_apply_bar
        f_n = normal_force(self.f_drag_n, self.piston_area_m2, p_rs, True, pressure_bar)
        return float(capacity(self.geometry_m, self.mu_static, f_n))


class ShiftElement:
    """Actuator and normal force of one element (its friction runs in the coupled loop).

    The normal force is :func:`bench_server.plant.models.shift_element.normal_forces`, the
    kernel's function, on this element's rows.
    """

    __slots__ = ("_el", "_fv", "actuator", "f_normal_n", "params", "torque_nm")

    def __init__(self, params: ShiftElementParams) -> None:
        """Build the element open and at rest."""
        self.params = params
        self.actuator = ClutchActuator(params.actuator)
        el = np.zeros((1, E_COLUMNS))
        el[0, E_GEOM], el[0, E_MUS] = params.geometry_m, params.mu_static
        el[0, E_AREA], el[0, E_FDRAG] = params.piston_area_m2, params.f_drag_n
        self._el = el
        self._fv = np.zeros((1, FV_COLUMNS))
        self.f_normal_n = params.f_drag_n
        self.torque_nm = 0.0

    def reset(self) -> None:
        """Open the element."""
        self.actuator.reset()
        self.f_normal_n = self.params.f_drag_n
        self.torque_nm = 0.0

    def normal_force_n(self) -> float:
        """Return the normal force from the actuator's pressure and gap state (the kernel's)."""
        coef, av = self.actuator.rows
        normal_forces(self._el, coef, av, self._fv)
        return float(self._fv[0, FV_FN])
