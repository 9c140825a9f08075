"""Friction models of paper section 2.2, one implementation for linear and rotational contacts.

Sign convention: ``v_rel`` is the speed of the body (or the driving shaft) relative to the
contact partner; the returned force acts *against* the body, so the body's equation is
``m dv/dt = f_applied - f_fric`` (paper Fig. 11).  For a rotational contact read force as
torque, mass as inertia, and speed as angular speed; the characteristic's ``geometry`` then
holds ``N (r_i + r_a)/2`` so that the limit is the clutch capacity of eq. 6.

Three models:

* :class:`KpkiFriction` -- the extended kpki model (paper Figs. 7 and 8, docs/models.md),
  one contact of the kernel's :func:`bench_server.plant.models.friction.kpki`.  In the
  paper's terms (the function integrates ``z = K_PI x_I``)::

      u      = K_PI (v_rel + x_I)
      F_lim  = F_stick            in STICK mode,  mu_slip(|v_rel|) geometry F_N in SLIP mode
      F_fric = clip(u, -F_lim, +F_lim)
      dx_I/dt = (v_rel + (F_fric - u) / (K_PI Ni)) / Ti       (LimPID anti-windup)
      STICK -> SLIP when |v_rel| > v0+,  SLIP -> STICK when |v_rel| < v0-

  While the limiter is inactive the integrator drives ``v_rel`` to zero: true sticking to the
  loop's tracking error (``dF/dt * Ti / K_PI`` for a force ramp), with no events.
* :class:`TanhFriction` -- the classical static model of eq. 7,
  ``F = tanh(v_rel / v0) mu(v_rel) F_N``, with a continuous peaked characteristic.
* :class:`EventFriction` -- a fixed-step event model in the style of the Modelica clutch
  (Otter et al. 1999): a zero crossing of ``v_rel`` is detected one step late, then the
  relative acceleration is held at zero (the friction force equals the force needed, so the
  residual speed at the event stays) until that force exceeds the stick limit.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.models.entry import entry
from bench_server.plant.models.friction import (
    L_COLUMNS,
    L_NI,
    L_TI,
    L_V0M,
    L_V0P,
    SLIP,
    STICK,
    kpki,
)
from bench_server.plant.models.friction_columns import (
    FV_COLUMNS,
    FV_F,
    FV_FN,
    FV_MODE,
    FV_U,
    FV_Y,
    FV_Z,
)
from bench_server.plant.models.lookup import tables
from bench_server.plant.models.pure import python
from bench_server.plant.models.shift_element import E_COLUMNS, E_GEOM, E_KS, E_MUS, capacity

if TYPE_CHECKING:
    from bench_server.plant.params import FrictionCharacteristic, KpkiParams


class FrictionMode(StrEnum):
    """Limit level of the kpki hysteresis (paper Fig. 8)."""

    STICK = "stick"
    SLIP = "slip"


def clutch_capacity_nm(
    n_surfaces: int, r_inner_m: float, r_outer_m: float, mu: float, f_normal_n: float
) -> float:
    """Return the torque capacity ``T_cap = N (r_i + r_a)/2 mu F_N`` of paper eq. 6.

    :raises BenchValueError: for a non-positive surface count or radii with ``r_inner > r_outer``.
    """
    if n_surfaces <= 0:
        raise BenchValueError(f"n_surfaces must be positive, got {n_surfaces}")
    if not 0.0 <= r_inner_m <= r_outer_m:
        raise BenchValueError(f"need 0 <= r_inner <= r_outer, got {r_inner_m}, {r_outer_m}")
    return float(python(capacity)(n_surfaces * (r_inner_m + r_outer_m) / 2.0, mu, f_normal_n))


class KpkiFriction:
    """Extended kpki friction element (a limited PI controller on the relative speed).

    One contact of :func:`bench_server.plant.models.friction.kpki`, the kernel's function:
    the element keeps that function's state row ``fv[0, FV_*]`` and its one-contact
    parameters (gain ``K_PI`` as the element's own gain and as the gain matrix of the stuck
    set ``{0}``), so the equations exist once.  The kernel integrates ``z = K_PI x_I`` in
    force units; :attr:`x_i` reads and writes it as ``z / K_PI``.

    :param params: PI gain, integral time, anti-windup factor and hysteresis speeds.
    :param characteristic: stick and slip levels and the contact geometry.
    """

    __slots__ = ("_el", "_fv", "_k", "_k_table", "_kpki", "_loop", "_mu")

    def __init__(self, params: KpkiParams, characteristic: FrictionCharacteristic) -> None:
        """Create the element stuck, with an empty integrator."""
        el = np.zeros((1, E_COLUMNS))
        el[0, E_GEOM] = characteristic.geometry
        el[0, E_MUS] = characteristic.mu_static
        el[0, E_KS] = params.k_pi
        self._el = el
        self._mu = tables([(characteristic.mu_slip.x, characteristic.mu_slip.y)])
        loop = np.zeros(L_COLUMNS)
        loop[L_TI], loop[L_NI] = params.ti_s, params.ni
        loop[L_V0P], loop[L_V0M] = params.v0_plus, params.v0_minus
        self._loop = loop
        self._k = params.k_pi
        self._k_table = np.zeros((2, 1, 1))  # gain matrix per stuck set: {} and {0}
        self._k_table[1, 0, 0] = params.k_pi
        self._fv = np.zeros((1, FV_COLUMNS))
        self._kpki = entry(kpki, el, self._mu, loop, self._k_table, self._fv, 0.0, 1.0)

    def reset(self) -> None:
        """Return to the stuck, unloaded initial state."""
        self._fv[:] = 0.0

    @property
    def mode(self) -> FrictionMode:
        """Limit level of the hysteresis."""
        return FrictionMode.STICK if self._fv[0, FV_MODE] == STICK else FrictionMode.SLIP

    @mode.setter
    def mode(self, mode: FrictionMode) -> None:
        self._fv[0, FV_MODE] = STICK if mode is FrictionMode.STICK else SLIP

    @property
    def x_i(self) -> float:
        """PI integrator in speed units, ``z / K_PI``."""
        return float(self._fv[0, FV_Z]) / self._k

    @x_i.setter
    def x_i(self, value: float) -> None:
        self._fv[0, FV_Z] = self._k * value

    @property
    def force(self) -> float:
        """Friction force of the last step."""
        return float(self._fv[0, FV_F])

    @property
    def saturated(self) -> bool:
        """True if the limiter was active in the last step."""
        return bool(self._fv[0, FV_F] != self._fv[0, FV_U])

    @property
    def stuck(self) -> bool:
        """True while the element holds (stick level, limiter inactive)."""
        return self.mode is FrictionMode.STICK and not self.saturated

    def step(self, v_rel: float, f_normal: float, dt_s: float) -> float:
        """Return the friction force for this step and advance the integrator.

        :param v_rel: relative speed at the start of the step.
        :param f_normal: normal force pressing the contact (>= 0).
        :param dt_s: step size.
        """
        fv = self._fv
        fv[0, FV_Y] = v_rel
        fv[0, FV_FN] = f_normal
        self._kpki(self._el, self._mu, self._loop, self._k_table, fv, dt_s, 1.0)
        return float(fv[0, FV_F])


class TanhFriction:
    """Classical friction model of paper eq. 7 (static, mass free; no true sticking).

    :param v0: speed scale of the tanh.
    :param characteristic: continuous peaked characteristic (``stribeck_speed``).
    """

    __slots__ = ("_char", "_v0", "force")

    def __init__(self, v0: float, characteristic: FrictionCharacteristic) -> None:
        """Create the model; it has no internal state besides the last force."""
        if v0 <= 0.0:
            raise BenchValueError(f"v0 must be positive, got {v0}")
        self._v0 = v0
        self._char = characteristic
        self.force = 0.0

    def mu(self, speed: float) -> float:
        """Return the continuous coefficient with its peak at zero speed."""
        c = self._char
        slip = c.mu_slip(speed)
        return slip + (c.mu_static - slip) * math.exp(-speed / c.stribeck_speed)

    def step(self, v_rel: float, f_normal: float, dt_s: float) -> float:
        """Return ``tanh(v/v0) mu(|v|) geometry F_N`` (``dt_s`` is unused: no state)."""
        speed = abs(v_rel)
        f = math.tanh(v_rel / self._v0) * self.mu(speed) * self._char.geometry * f_normal
        self.force = f
        return f


class EventFriction:
    """Fixed-step event-based friction in the style of the Modelica clutch.

    Unlike the two models above it needs the force the rest of the system applies to the
    contact (``f_applied``): the stuck element returns exactly that force, so that the
    relative acceleration is zero.  This is the "mass-integrated" information the paper says
    does not scale to many coupled clutches.

    :param characteristic: stick limit (break-away) and slip level.
    """

    __slots__ = ("_char", "_dir", "_moved", "force", "stuck")

    def __init__(self, characteristic: FrictionCharacteristic) -> None:
        """Create the element stuck."""
        self._char = characteristic
        self.stuck = True
        self._dir = 0.0
        self._moved = False
        self.force = 0.0

    def reset(self) -> None:
        """Return to the stuck initial state."""
        self.stuck = True
        self._dir = 0.0
        self._moved = False
        self.force = 0.0

    def step(self, v_rel: float, f_normal: float, f_applied: float, dt_s: float) -> float:
        """Return the friction force for this step (``dt_s`` is unused: no integrator).

        :param v_rel: relative speed at the start of the step.
        :param f_normal: normal force.
        :param f_applied: force the rest of the system applies in the direction of ``v_rel``.
        :param dt_s: step size.
        """
        char = self._char
        if not self.stuck and (v_rel * self._dir > 0.0):
            self._moved = True
        elif not self.stuck and self._moved:
            # zero crossing detected one step late: stick with the residual speed
            self.stuck = True
        if self.stuck:
            if abs(f_applied) <= char.stick_limit(f_normal):
                self.force = f_applied
                return f_applied
            self.stuck = False
            self._dir = 1.0 if f_applied > 0.0 else -1.0
            self._moved = v_rel * self._dir > 0.0
        f = self._dir * char.slip_limit(abs(v_rel), f_normal)
        self.force = f
        return f
