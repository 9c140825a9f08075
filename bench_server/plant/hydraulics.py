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

Transitions, exactly paper Table 1 (DOMAIN.md 4.2), p_set from the valve lookup table:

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

from bench_server.plant.pt2 import Pt2

if TYPE_CHECKING:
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

_S1, _S2, _S3, _S4 = ActuatorState.S1, ActuatorState.S2, ActuatorState.S3, ActuatorState.S4


class ClutchActuator:
    """Hydraulic actuator of one shift element (sans-I/O, fixed step).

    :param params: validated actuator parameters.
    """

    __slots__ = (
        "_a0",
        "_d0",
        "_p",
        "_post",
        "_pre",
        "last_transition",
        "p_set_bar",
        "pressure_bar",
        "s",
        "state",
    )

    def __init__(self, params: ActuatorParams) -> None:
        """Build the actuator at rest in S1."""
        self._p = params
        self._a0 = params.p_rs_apply_bar - params.dp_rs_apply_bar
        self._d0 = params.p_rs_release_bar - params.dp_rs_release_bar
        self._pre = Pt2(params.pre_gap)
        self._post = Pt2(params.post_gap)
        self.state = _S1
        self.s = 0.0
        self.p_set_bar = 0.0
        self.pressure_bar = params.p_base_bar
        self.last_transition: Transition | None = None
        self.reset()

    @property
    def params(self) -> ActuatorParams:
        """The parameters this actuator was built with."""
        return self._p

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
        :raises ValueError: if ``s`` is outside [0, 1].
        """
        if not 0.0 <= s <= 1.0:
            raise ValueError(f"s must lie in [0, 1], got {s}")
        if state is _S1:
            s = 0.0
        elif state is _S3:
            s = 1.0
        self.state = state
        self.s = s
        self.p_set_bar = 0.0
        self.last_transition = None
        p0 = self.moore_output() if pressure_bar is None else pressure_bar
        self._pre.reset(p0)
        self._post.reset(p0)
        self.pressure_bar = p0

    def target_pressure_bar(self, valve_command_ma: float) -> float:
        """Return p_set for a valve command, from the valve lookup table."""
        return self._p.valve(valve_command_ma)

    def moore_output(self) -> float:
        """Return the pressure level the active state asks for (before the PT2 pair)."""
        st = self.state
        if st is _S1:
            return self._p.p_base_bar
        if st is _S2:
            return self._a0 + self._p.dp_rs_apply_bar * self.s
        if st is _S3:
            return self.p_set_bar
        return self._d0 + self._p.dp_rs_release_bar * self.s

    def _transition(self, p_set: float) -> Transition | None:
        p = self._p
        st, s = self.state, self.s
        if st is _S1:
            return Transition.T12 if p_set >= self._a0 else None
        if st is _S2:
            if p_set >= p.p_rs_apply_bar and s >= 1.0:
                return Transition.T23
            if p_set < p.p_rs_release_bar and s > 0.0:
                return Transition.T24
            if p_set <= p.p_base_bar and s <= 0.0:
                return Transition.T21
            return None
        if st is _S3:
            return Transition.T34 if p_set < p.p_rs_release_bar else None
        if p_set >= p.p_rs_apply_bar:
            if s >= 1.0:
                return Transition.T43
            if s > 0.0:
                return Transition.T42
            return None
        if p_set < p.p_rs_release_bar and s <= 0.0:
            return Transition.T41
        return None

    def step(self, valve_command_ma: float, dt_s: float, supply: bool = True) -> float:
        """Advance one fixed step with the given valve command; return the pressure in bar.

        :param valve_command_ma: valve command, mapped to p_set by the valve table.
        :param dt_s: step size.
        :param supply: oil supply available; without it p_set and every state's target
            pressure are zero, so the actuator releases and the pressure decays to zero.
        """
        p = self._p
        p_set = p.valve(valve_command_ma) if supply else 0.0
        self.p_set_bar = p_set
        tr = self._transition(p_set)
        self.last_transition = tr
        if tr is not None:
            self.state = EDGES[tr][1]
        st = self.state
        if st is _S2:
            self.s = min(1.0, self.s + dt_s / p.t_gap_s)
        elif st is _S4:
            self.s = max(0.0, self.s - dt_s / p.t_gap_s)
        target = self.moore_output() if supply else 0.0
        y_pre = self._pre.step(target, dt_s)
        y_post = self._post.step(target, dt_s)
        s = self.s
        pressure = (1.0 - s) * y_pre + s * y_post
        if pressure < 0.0:
            pressure = 0.0
        elif pressure > p.p_max_bar:
            pressure = p.p_max_bar
        self.pressure_bar = pressure
        return pressure


def valve_command_for(params: ActuatorParams, p_set_bar: float) -> float:
    """Return the smallest valve command whose target pressure is ``p_set_bar``.

    Inverts the valve table on its first rising segment that contains ``p_set_bar``.

    :raises ValueError: if the valve table never gives that pressure.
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
    raise ValueError(f"the valve table never gives {p_set_bar} bar")
