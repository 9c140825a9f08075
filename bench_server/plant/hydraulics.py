"""Clutch actuator of paper section 2.1: Moore machine S1..S4, gap variable s, blended PT2 pair.

States and their Moore outputs (the target the pressure build-up follows), pressures in bar:

======  ==========================================  =====================================
state   meaning                                     output p_M
======  ==========================================  =====================================
S1      inactive, de-aeration                       p_b
S2      apply plateau, plunger covers the gap       p_a(s) = p_rs^a - dp_rs^a (1 - s)
S3      fully applied                               p_set
S4      release plateau, plunger returns            p_d(s) = p_rs^d - dp_rs^d (1 - s)
======  ==========================================  =====================================

Transitions, exactly paper Table 1 (docs/models.md), p_set from the valve lookup table:

======  =====  =====  ========================  ==========
name    from   to     condition on p_set        on s
======  =====  =====  ========================  ==========
T12     S1     S2     >= p_rs^a - dp_rs^a       --
T21     S2     S1     <= p_b                    <= 0
T23     S2     S3     >= p_rs^a                 >= 1
T24     S2     S4     <  p_rs^d                 > 0
T34     S3     S4     <  p_rs^d                 --
T41     S4     S1     <  p_rs^d                 <= 0
T42     S4     S2     >= p_rs^a                 > 0
T43     S4     S3     >= p_rs^a                 >= 1
======  =====  =====  ========================  ==========

Per step, in this order: (1) at most one transition fires, evaluated on the state and ``s``
at the start of the step and the new ``p_set`` (T43 is tried before T42, since both hold at
``s >= 1``); (2) ``s`` integrates in the new state, ``ds/dt = +1/t_gap`` in S2 and
``-1/t_gap`` in S4 (paper eq. 2, printed without its derivative), held otherwise, clamped to
[0, 1]; (3) the Moore output drives both PT2 elements; (4) the pressure is their blend

    p_s = (1 - s) * y_pre + s * y_post

clamped to [0, p_max].  **Note on paper eqs. 3-5:** the text says the pre-gap PT2 is fully
active at s = 0 and the post-gap PT2 at s = 1, but the printed equations set K_B1 = s on the
first (pre-gap) element, which swaps them.  This module implements the text's intent.

Two consequences of Table 1 are kept as they are rather than patched: in S4 with
``p_rs^d <= p_set < p_rs^a`` the plunger keeps returning, and once ``s`` reaches 0 there no
apply transition exists (T42 and T43 need ``s > 0``), so the actuator waits at the release
plateau's foot until ``p_set`` drops below p_rs^d (T41) and then re-applies through S1.
Likewise S2 with ``p_rs^a - dp_rs^a <= p_set < p_rs^a`` holds at ``s = 1`` below S3.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.models.actuator import (
    A_A0,
    A_D0,
    A_DPA,
    A_DPD,
    A_PB,
    AV_COLUMNS,
    AV_P,
    AV_POST,
    AV_PRE,
    AV_PSET,
    AV_S,
    AV_STATE,
    actuator,
    actuator_coeffs,
    moore_output,
)
from bench_server.plant.models.entry import entry
from bench_server.plant.models.pure import python

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.params import ActuatorParams


class ActuatorState(StrEnum):
    """Active step of the actuator's Moore machine."""

    S1 = "S1"
    S2 = "S2"
    S3 = "S3"
    S4 = "S4"


class Transition(StrEnum):
    """The eight transitions of paper Table 1."""

    T12 = "T12"
    T21 = "T21"
    T23 = "T23"
    T24 = "T24"
    T34 = "T34"
    T41 = "T41"
    T42 = "T42"
    T43 = "T43"


#: (from, to) of every transition, for checks and tests.
EDGES: dict[Transition, tuple[ActuatorState, ActuatorState]] = {
    Transition.T12: (ActuatorState.S1, ActuatorState.S2),
    Transition.T21: (ActuatorState.S2, ActuatorState.S1),
    Transition.T23: (ActuatorState.S2, ActuatorState.S3),
    Transition.T24: (ActuatorState.S2, ActuatorState.S4),
    Transition.T34: (ActuatorState.S3, ActuatorState.S4),
    Transition.T41: (ActuatorState.S4, ActuatorState.S1),
    Transition.T42: (ActuatorState.S4, ActuatorState.S2),
    Transition.T43: (ActuatorState.S4, ActuatorState.S3),
}

_S1, _S3 = ActuatorState.S1, ActuatorState.S3
#: the kernel's state numbers 0..3 as ActuatorState, and the transition of each edge
_STATES = tuple(ActuatorState)
_FIRED = {(_STATES.index(a), _STATES.index(b)): tr for tr, (a, b) in EDGES.items()}


class ClutchActuator:
    """Hydraulic actuator of one shift element (sans-I/O, fixed step).

    One actuator of :func:`bench_server.plant.models.actuator.actuator`, the kernel's
    function: the object keeps that function's parameter row and state row ``av[0, AV_*]``
    and calls it, so the equations exist once.

    :param params: validated actuator parameters.
    """

    __slots__ = ("_actuator", "_av", "_cmd", "_coef", "_p", "_valve", "last_transition")

    def __init__(self, params: ActuatorParams) -> None:
        """Build the actuator at rest in S1."""
        self._p = params
        self._coef, self._valve = actuator_coeffs([params])
        self._av = np.zeros((1, AV_COLUMNS))
        self._cmd = np.zeros(1)
        self._actuator = entry(
            actuator, self._coef, self._valve, self._av, self._cmd, True, 0.0, np.inf, 1.0, 1.0
        )
        self.last_transition: Transition | None = None
        self.reset()

    @property
    def params(self) -> ActuatorParams:
        """The parameters this actuator was built with."""
        return self._p

    @property
    def state(self) -> ActuatorState:
        """Active step of the Moore machine."""
        return _STATES[int(self._av[0, AV_STATE])]

    @property
    def s(self) -> float:
        """Gap variable in [0, 1]."""
        return float(self._av[0, AV_S])

    @property
    def p_set_bar(self) -> float:
        """Target pressure of the last step's valve command (zero without supply)."""
        return float(self._av[0, AV_PSET])

    @property
    def pressure_bar(self) -> float:
        """Pressure after the last step."""
        return float(self._av[0, AV_P])

    def reset(
        self,
        state: ActuatorState = ActuatorState.S1,
        s: float = 0.0,
        pressure_bar: float | None = None,
    ) -> None:
        """Put the actuator at rest in ``state`` with gap variable ``s``.

        :param state: initial step; S1 forces ``s = 0`` and S3 forces ``s = 1``.
        :param s: initial gap variable in [0, 1] (used by S2 and S4, e.g. a residual
            pressure: paper Fig. 5 scenario II starts in S4).
        :param pressure_bar: initial pressure; defaults to the state's Moore output.
        :raises BenchValueError: if ``s`` is outside [0, 1].
        """
        if not 0.0 <= s <= 1.0:
            raise BenchValueError(f"s must lie in [0, 1], got {s}")
        if state is _S1:
            s = 0.0
        elif state is _S3:
            s = 1.0
        av = self._av[0]
        av[:] = 0.0
        av[AV_STATE] = _STATES.index(state)
        av[AV_S] = s
        self.last_transition = None
        p0 = self.moore_output() if pressure_bar is None else pressure_bar
        av[AV_PRE] = av[AV_POST] = av[AV_P] = p0

    @property
    def rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The kernel's parameter row ``coef[0, A_*]`` and state row ``av[0, AV_*]`` (live)."""
        return self._coef, self._av

    def target_pressure_bar(self, valve_command_ma: float) -> float:
        """Return p_set for a valve command, from the valve lookup table."""
        return self._p.valve(valve_command_ma)

    def moore_output(self) -> float:
        """Return the pressure level the active state asks for (before the PT2 pair)."""
        av, c = self._av[0], self._coef[0]
        levels = (c[A_PB], c[A_A0], c[A_DPA], c[A_D0], c[A_DPD])
        return float(python(moore_output)(int(av[AV_STATE]), av[AV_S], av[AV_PSET], levels))

    def step(self, valve_command_ma: float, dt_s: float, supply: bool = True) -> float:
        """Advance one fixed step with the given valve command; return the pressure in bar.

        :param valve_command_ma: valve command, mapped to p_set by the valve table.
        :param dt_s: step size.
        :param supply: oil supply available; without it p_set and every state's target
            pressure are zero, so the actuator releases and the pressure decays to zero.
        """
        av = self._av
        before = int(av[0, AV_STATE])
        self._cmd[0] = valve_command_ma
        self._actuator(self._coef, self._valve, av, self._cmd, bool(supply), dt_s, np.inf, 1.0, 1.0)
        self.last_transition = _FIRED.get((before, int(av[0, AV_STATE])))
        return float(av[0, AV_P])


def valve_command_for(params: ActuatorParams, p_set_bar: float) -> float:
    """Return the smallest valve command whose target pressure is ``p_set_bar``.

    Inverts the valve table on its first rising segment that contains ``p_set_bar``.

    :raises BenchValueError: if the valve table never gives that pressure.
    """
    xs, ys = params.valve.x, params.valve.y
    for i in range(1, len(xs)):
        y0, y1 = ys[i - 1], ys[i]
        if y0 == p_set_bar:
            return xs[i - 1]
        if y0 < p_set_bar <= y1:
            return xs[i - 1] + (xs[i] - xs[i - 1]) * (p_set_bar - y0) / (y1 - y0)
    if ys[-1] == p_set_bar:
        return xs[-1]
    raise BenchValueError(f"the valve table never gives {p_set_bar} bar")
