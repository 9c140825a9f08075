"""The bench kernel: each substep composes the model functions in order.

Per substep ``h`` of bench ``b``, everything from the state at the substep's start:

1. normal forces from the actuators (:func:`.shift_element.normal_forces`);
2. friction torques of the coupled kpki loop (:func:`.friction.kpki`);
3. machine torques (:func:`.dyno.input_machine`, :func:`.dyno.output_machine`);
4. the actuators advance (:func:`.actuator.actuator`);
5. the park lock, when enabled, adds its torque to the output shaft's
   (:func:`.park_lock.park_lock`);
6. the gear train integrates and the slips follow (:func:`.gear_train.gear_train`).

Parameters travel as one :class:`Coeffs`, the state of ``n`` benches as one :class:`State`
(leading bench axis ``b`` everywhere), the per-cycle inputs as one :class:`Schedule`.  Each
field is an array whose columns are named by the constants of the model that owns it; once
per cycle the kernel takes bench ``b``'s rows (``s.actuator[b]``, ...) and hands the model
functions those plain arrays.

:func:`cycle` is compiled without numba's reference counting (``_nrt=False``): every call of
a model function would otherwise increment and decrement the reference count of each array
it gets (an atomic operation each, ~20 per substep), which cost as much as the physics.
Nothing in the cycle allocates (numba refuses to compile an allocation without it), and
every array it touches is owned by the caller for the whole call.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numba import njit

from bench_server.plant.effects import pack_effects
from bench_server.plant.models.actuator import AV_COLUMNS, AV_P, actuator, actuator_coeffs
from bench_server.plant.models.dyno import (
    D_TINM,
    D_TOUTM,
    DYNO_STATES,
    dyno_coeffs,
    input_machine,
    output_machine,
)
from bench_server.plant.models.effects import (
    N_COLUMNS,
    N_EFRIC,
    N_EMESH,
    N_FILL,
    N_MUF,
    N_PLINE,
    N_SUPF,
    N_TOIL,
    N_TSIN,
    N_TSOUT,
    N_WDIN,
    N_WDOUT,
    X_ON_DRAG,
    X_ON_LOSS,
    X_ON_SHAFT,
    X_ON_SUPPLY,
    X_PLINE0,
)
from bench_server.plant.models.friction import kpki
from bench_server.plant.models.friction_columns import FV_COLUMNS, FV_F, FV_Y
from bench_server.plant.models.gear_train import T_LOSS, acceleration_map, gear_train
from bench_server.plant.models.lookup import tables
from bench_server.plant.models.losses import drag, input_losses
from bench_server.plant.models.oil import oil_properties, oil_temperature
from bench_server.plant.models.park_lock import PARK_STATES, PK_ON, park_coeffs, park_lock
from bench_server.plant.models.shafts import shaft_torques, shaft_twist
from bench_server.plant.models.shift_element import E_FDRAG, normal_forces
from bench_server.plant.models.supply import supply

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams, Matrices

F64 = np.float64
#: numba option (not in its type stubs): compile without reference counting, see above
NO_REFCOUNT: dict[str, Any] = {"_nrt": False}

# columns of a cycle record: then pressures, slips and torques, ne columns each, then the
# effects' oil temperature, line pressure and shaft torques (record_width)
R_W_IN, R_W_OUT, R_QDOT_IN, R_QDOT_OUT, R_T_IN_M, R_T_OUT_M, R_LOSS = range(7)
R_PRESSURE = 7
R_EXTRA = 4
#: line pressure (bar) below which the Not-P piston cannot hold the pawl out: emergency P
NOT_P_MIN_BAR = 3.0


def record_width(ne: int) -> int:
    """Columns of a cycle record with ``ne`` elements."""
    return R_PRESSURE + 3 * ne + R_EXTRA


class Coeffs(NamedTuple):
    """Every parameter of one bench configuration, packed for the kernel.

    ``actuator[k, A_*]`` and ``valve[k]`` (:mod:`.actuator`); ``element[k, E_*]`` and the
    slip tables ``mu[k]`` (:mod:`.shift_element`); ``loop[L_*]`` and ``k_table[mask]``
    (:mod:`.friction`); ``dyno[DI_*/DO_*]`` (:mod:`.dyno`); the slip map ``g`` and the
    acceleration map ``accel[M_*]`` (:mod:`.gear_train`); the effects' parameters ``fx[X_*]``,
    per element ``dr[k, D_*]``, the gear efficiency ``eta[mask]`` and the friction factor
    table ``mu_t`` (:mod:`.effects`); the park lock ``park[PK_*]`` (:mod:`.park_lock`).
    """

    actuator: NDArray[F64]
    valve: NDArray[F64]
    element: NDArray[F64]
    mu: NDArray[F64]
    loop: NDArray[F64]
    k_table: NDArray[F64]
    dyno: NDArray[F64]
    g: NDArray[F64]
    accel: NDArray[F64]
    fx: NDArray[F64]
    dr: NDArray[F64]
    eta: NDArray[F64]
    mu_t: NDArray[F64]
    park: NDArray[F64]


class State(NamedTuple):
    """The state of ``n`` benches.

    ``actuator[b, k, AV_*]``, ``friction[b, k, FV_*]``, ``dyno[b, D_*]``, coordinates
    ``q[b]`` and their last derivative ``qdot[b]``, ``meter[b, T_LOSS/T_TIME]``, the
    effects' state ``env[b, N_*]`` (:mod:`.effects`), the park lock ``park[b, PV_*]``.
    """

    actuator: NDArray[F64]
    friction: NDArray[F64]
    dyno: NDArray[F64]
    q: NDArray[F64]
    qdot: NDArray[F64]
    meter: NDArray[F64]
    env: NDArray[F64]
    park: NDArray[F64]


class Schedule(NamedTuple):
    """Inputs per bench and cycle.

    Valve commands ``cmd[b, c, k]`` (mA), pump on, drives enabled, input torque set point
    (N*m), output speed set point (rad/s) and P commanded (park lock), each ``[b, c]``.
    """

    cmd: NDArray[F64]
    pump: NDArray[np.bool_]
    enabled: NDArray[np.bool_]
    torque_set: NDArray[F64]
    speed_set: NDArray[F64]
    park: NDArray[np.bool_]


@njit(cache=True)
def record(s: State, b: int, r: NDArray[F64]) -> None:
    """Write bench ``b``'s end-of-cycle record ``r``.

    ``[w_in, w_out, qdot_in, qdot_out, T_in_m, T_out_m, loss, p_k..., y_k..., f_k...]``.
    """
    ne = s.friction.shape[1]
    r[R_W_IN] = s.q[b, 0]
    r[R_W_OUT] = s.q[b, 1]
    r[R_QDOT_IN] = s.qdot[b, 0]
    r[R_QDOT_OUT] = s.qdot[b, 1]
    r[R_T_IN_M] = s.dyno[b, D_TINM]
    r[R_T_OUT_M] = s.dyno[b, D_TOUTM]
    r[R_LOSS] = s.meter[b, T_LOSS]
    for k in range(ne):
        r[R_PRESSURE + k] = s.actuator[b, k, AV_P]
        r[R_PRESSURE + ne + k] = s.friction[b, k, FV_Y]
        r[R_PRESSURE + 2 * ne + k] = s.friction[b, k, FV_F]
    x = R_PRESSURE + 3 * ne
    env = s.env[b]
    r[x], r[x + 1], r[x + 2], r[x + 3] = env[N_TOIL], env[N_PLINE], env[N_TSIN], env[N_TSOUT]


@njit(cache=True, **NO_REFCOUNT)  # type: ignore[untyped-decorator]
def cycle(
    c: Coeffs,
    s: State,
    b: int,
    cmd: NDArray[F64],
    pump: bool,
    en: bool,
    t_set: float,
    w_set: float,
    nsub: int,
    h: float,
    park: bool,
) -> None:
    """Advance bench ``b`` one cycle of ``nsub`` substeps ``h`` with constant inputs.

    Compiled without reference counting (see the module docstring): the hot loop borrows
    the caller's arrays.
    """
    act, valve, el, mu, loop, k_table, dp, g, accel, fx, dr, eta, mu_t = c[:13]
    pc, pv = c.park, s.park[b]
    parked = pc[PK_ON] != 0.0  # off: the cycle is exactly the one without a park lock
    # bench b's rows, taken once per cycle: the model functions index plain per-bench arrays
    av, fv, dyn = s.actuator[b], s.friction[b], s.dyno[b]
    q, qdot, meter, env = s.q[b], s.qdot[b], s.meter[b], s.env[b]
    # the oil's properties change over minutes: once per cycle
    oil_properties(fx, mu_t, env)
    mu_f, fill = env[N_MUF], env[N_FILL]
    on_drag, on_loss = fx[X_ON_DRAG] != 0.0, fx[X_ON_LOSS] != 0.0
    on_supply, on_shaft = fx[X_ON_SUPPLY] != 0.0, fx[X_ON_SHAFT] != 0.0
    p_line = fx[X_PLINE0]
    for _ in range(nsub):
        normal_forces(el, act, av, fv)
        kpki(el, mu, loop, k_table, fv, h, mu_f)
        if on_drag:
            drag(dr, fx, env, fv)
        w_din, w_dout = (env[N_WDIN], env[N_WDOUT]) if on_shaft else (q[0], q[1])
        t_in = input_machine(dp, dyn, w_din, en, t_set, h)
        t_out = output_machine(dp, dyn, w_dout, en, w_set, h)
        if on_shaft:
            shaft_torques(fx, env, q[0], q[1], t_in, t_out, h)
            t_in, t_out = env[N_TSIN], env[N_TSOUT]
        if on_supply:
            supply(fx, dr, act, av, env, q[0], pump, h)
            p_line = env[N_PLINE]
            actuator(act, valve, av, cmd, True, h, p_line, fill * env[N_SUPF], fill)
        else:
            actuator(act, valve, av, cmd, pump, h, np.inf, fill, fill)
        if on_loss:
            t_loss = input_losses(fx, eta, env, fv, t_in, q[0], p_line)
            env[N_EMESH] += h * t_loss * q[0]
            t_in -= t_loss
        if parked:  # the Not-P piston needs the line (emergency P when it is lost)
            held = p_line >= NOT_P_MIN_BAR if on_supply else pump
            t_out += park_lock(pc, pv, q[1], park, held, h)
        gear_train(g, accel, q, qdot, meter, fv, t_in, t_out, h)
        env[N_EFRIC] += h * meter[T_LOSS]
        if on_shaft:
            shaft_twist(env, q[0], q[1], h)
    oil_temperature(fx, env, nsub * h)


@njit(cache=True)
def run_cycles(c: Coeffs, s: State, u: Schedule, nsub: int, h: float, rec: NDArray[F64]) -> None:
    """Advance every bench ``b`` through ``u.cmd.shape[1]`` cycles of ``nsub`` substeps.

    When ``rec`` has a cycle axis (``rec.shape[1] == cycles``) each cycle's end is recorded
    (:func:`record`).  The bench loop is outermost: a bench's figures do not depend on how
    many benches run with it.
    """
    for b in range(s.q.shape[0]):
        bench_cycles(c, s, b, u, nsub, h, rec)


@njit(cache=True)
def run_cycles_each(
    cs: Coeffs, s: State, u: Schedule, nsub: int, h: float, rec: NDArray[F64]
) -> None:
    """:func:`run_cycles` with each bench's own parameters: bench ``b`` takes row ``b``.

    Every field of ``cs`` has a leading bench axis (the :class:`Coeffs` of ``n``
    configurations of one structure, stacked); a calibration evaluates its candidate
    parameter sets as the rows of one call.
    """
    for b in range(s.q.shape[0]):
        c = Coeffs(
            cs.actuator[b], cs.valve[b], cs.element[b], cs.mu[b], cs.loop[b], cs.k_table[b],
            cs.dyno[b], cs.g[b], cs.accel[b], cs.fx[b], cs.dr[b], cs.eta[b], cs.mu_t[b],
            cs.park[b],
        )  # fmt: skip
        bench_cycles(c, s, b, u, nsub, h, rec)


@njit(cache=True)
def bench_cycles(
    c: Coeffs, s: State, b: int, u: Schedule, nsub: int, h: float, rec: NDArray[F64]
) -> None:
    """Advance bench ``b`` through its schedule; record each cycle's end if ``rec`` has cycles."""
    nc = u.cmd.shape[1]
    recording = rec.shape[1] == nc and nc > 0
    for cy in range(nc):
        cmd, pump, en = u.cmd[b, cy], u.pump[b, cy], u.enabled[b, cy]
        t_set, w_set, park = u.torque_set[b, cy], u.speed_set[b, cy], u.park[b, cy]
        cycle(c, s, b, cmd, pump, en, t_set, w_set, nsub, h, park)
        if recording:
            record(s, b, rec[b, cy])


def pack(p: BenchParams, mx: Matrices) -> Coeffs:
    """Pack the parameters ``p`` (with its precomputed matrices ``mx``) for the kernel."""
    act, valve = actuator_coeffs([e.actuator for e in p.elements])
    el = np.array(
        [
            [e.geometry_m, e.mu_static, e.piston_area_m2, e.f_drag_n, mx.k_single[k]]
            for k, e in enumerate(p.elements)
        ]
    )
    fr = p.friction
    fx, dr, eta, mu_t = pack_effects(p)
    mu_tab = tables([(e.mu_slip.x, e.mu_slip.y) for e in p.elements])
    if p.effects.drag.enabled:  # the viscous drag replaces the constant drag torque
        el[:, E_FDRAG] = 0.0
    return Coeffs(
        act,
        valve,
        el,
        mu_tab,
        np.array([fr.ti_s, fr.ni, fr.v0_plus_rad_s, fr.v0_minus_rad_s]),
        mx.k_table,
        dyno_coeffs(p.input_dyno, p.output_dyno),
        mx.g,
        acceleration_map(mx.a_in, mx.a_out, mx.a_el),
        fx,
        dr,
        eta,
        mu_t,
        park_coeffs(p.park),
    )


def new_state(n: int, ne: int, dof: int) -> State:
    """Zeroed state of ``n`` benches with ``ne`` elements and ``dof`` coordinates."""
    return State(
        np.zeros((n, ne, AV_COLUMNS)),
        np.zeros((n, ne, FV_COLUMNS)),
        np.zeros((n, DYNO_STATES)),
        np.zeros((n, dof)),
        np.zeros((n, dof)),
        np.zeros((n, 2)),
        np.zeros((n, N_COLUMNS)),
        np.zeros((n, PARK_STATES)),
    )
