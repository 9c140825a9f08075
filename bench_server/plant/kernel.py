"""The bench plant on the compiled kernel: many benches, one bench, and the reference.

:class:`BatchBench` holds ``n`` independent benches of one configuration as a
:class:`~bench_server.plant.models.bench.State` (named arrays with a leading bench axis) and
advances them with :func:`~bench_server.plant.models.bench.run_cycles`, which composes the
model functions of :mod:`bench_server.plant.models`.  :class:`FastBench` is one bench with a
``step(inputs) -> outputs`` interface; :class:`ReferenceBench` is the same bench executing
the same functions uncompiled (:func:`~bench_server.plant.models.pure.uncompiled`), the
readable reference that the tests hold the compiled kernel to.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.bench import Matrices, initial_speeds
from bench_server.plant.models.actuator import AV_P, AV_POST, AV_PRE, AV_S, AV_STATE, S1, S3
from bench_server.plant.models.bench import (
    Coeffs,
    Schedule,
    State,
    new_state,
    pack,
    record_width,
    run_cycles,
)
from bench_server.plant.models.dyno import D_TINM, D_TOUTM
from bench_server.plant.models.effects import (
    N_PLINE,
    N_TOIL,
    N_TSIN,
    N_TSOUT,
    N_WDIN,
    N_WDOUT,
    X_TSET,
)
from bench_server.plant.models.entry import entry
from bench_server.plant.models.friction_columns import FV_F, FV_FN, FV_Y
from bench_server.plant.models.gear_train import T_LOSS, T_TIME, kinetic, slips
from bench_server.plant.models.park_lock import (
    PARK_ENGAGED,
    PV_BLOCKED,
    PV_RATCHETS,
    PV_STATE,
    PV_TORQUE,
)
from bench_server.plant.models.pure import uncompiled
from bench_server.plant.ports import PARK_STATE_NAMES, PlantInputs, PlantOutputs

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

F64 = np.float64
STATES = ("S1", "S2", "S3", "S4")


def _entry(run: Any, coeffs: Coeffs, state: State) -> Any:
    """Return the compiled overload of ``run`` for these containers, to call directly.

    Numba types every argument of every call (slow for named tuples: tens of microseconds
    per cycle); the containers' types never change for one bench, so the overload is
    looked up once (:func:`~bench_server.plant.models.entry.entry`).
    """
    flag, value = np.zeros((1, 1), dtype=np.bool_), np.zeros((1, 1))
    sched = Schedule(np.zeros((1, 1, 1)), flag, flag, value, value, flag)
    return entry(run, coeffs, state, sched, 1, 1.0, np.zeros((1, 1, 1)))


def reset_rows(
    p: BenchParams,
    g: NDArray[F64],
    st: State,
    r: slice,
    gear: str | None,
    w_out_rad_s: float,
    pressure_bar: float,
    slips_fn: Any = slips,
) -> None:
    """Put the benches ``r`` of ``st`` at rest, or rolling in ``gear`` (see ``BatchBench.reset``).

    :param g: the slip map of ``p`` (``Matrices.g``); :param slips_fn: the compiled
        :func:`~bench_server.plant.models.gear_train.slips` or the reference's.
    """
    st.q[r] = initial_speeds(p, gear, w_out_rad_s)
    engaged = p.train.gears[gear].elements if gear is not None else ()
    for arr in (st.actuator, st.friction, st.dyno, st.qdot, st.meter, st.env, st.park):
        arr[r] = 0.0
    ef = p.effects
    st.env[r, N_TOIL] = ef.oil.initial_c
    st.env[r, N_PLINE] = ef.supply.line_pressure_bar  # a bench that has been running
    st.env[r, N_WDIN] = st.q[r, 0]
    st.env[r, N_WDOUT] = st.q[r, 1]
    av, fv = st.actuator, st.friction
    for k, e in enumerate(p.elements):
        on = e.name in engaged
        av[r, k, AV_STATE] = S3 if on else S1
        av[r, k, AV_S] = 1.0 if on else 0.0
        p0 = pressure_bar if on else e.actuator.p_base_bar
        av[r, k, AV_PRE] = av[r, k, AV_POST] = av[r, k, AV_P] = p0
        fv[r, k, FV_FN] = e.f_drag_n  # an open element's; recomputed before every use
    y = np.zeros((st.q.shape[0], len(p.elements)))
    slips_fn(st.q, g, y)
    fv[r, :, FV_Y] = y[r]


class BatchBench:
    """``n`` independent benches with the same parameters, stepped by the compiled kernel.

    :param params: validated bench parameters.
    :param n: number of benches.

    ``coeffs`` holds the packed parameters, ``state`` the state of all benches (see
    :mod:`bench_server.plant.models.bench`).
    """

    #: the kernel and its helpers (compiled); :class:`ReferenceBench` runs them uncompiled
    _run: Any = staticmethod(run_cycles)
    _slips: Any = staticmethod(slips)
    _kinetic: Any = staticmethod(kinetic)

    def __init__(self, params: BenchParams, n: int = 1) -> None:
        """Allocate the state of ``n`` benches at rest."""
        if n < 1:
            raise BenchValueError(f"need at least one bench, got {n}")
        self.params = params
        self.mx = Matrices(params)
        self.coeffs = pack(params, self.mx)
        self.n = n
        self.ne = len(params.elements)
        self.state = new_state(n, self.ne, params.train.dof)
        self._kernel = _entry(self._run, self.coeffs, self.state)
        self._g_shafts = np.ascontiguousarray(params.train.G, dtype=F64)
        self.reset()

    @property
    def element_names(self) -> tuple[str, ...]:
        """Shift element names in the order of all per-element axes."""
        return self.params.train.element_names

    def reset(
        self,
        gear: str | None = None,
        w_out_rad_s: float = 0.0,
        pressure_bar: float = 10.0,
        bench: int | None = None,
    ) -> None:
        """Put every bench (or only ``bench``) at rest, or rolling in ``gear``.

        :param gear: gear whose elements start applied (S3 at ``pressure_bar``).
        :param w_out_rad_s: output speed to start at (input follows the gear's ratio).
        :param pressure_bar: pressure of the applied elements.
        :param bench: the one bench to reset (default: all).
        """
        r = slice(None) if bench is None else slice(bench, bench + 1)
        reset_rows(self.params, self.mx.g, self.state, r, gear, w_out_rad_s, pressure_bar,
                   self._slips)  # fmt: skip

    def run(
        self,
        cmd: NDArray[F64],
        pump: NDArray[np.bool_],
        enabled: NDArray[np.bool_],
        torque_set_nm: NDArray[F64],
        speed_set_rad_s: NDArray[F64],
        record: bool = True,
        park: NDArray[np.bool_] | None = None,
    ) -> NDArray[F64] | None:
        """Advance all benches through a schedule of cycles.

        :param cmd: valve commands ``(n, cycles, elements)`` in mA.
        :param pump: ``(n, cycles)``; :param enabled: ``(n, cycles)``.
        :param torque_set_nm: input torque set points ``(n, cycles)``.
        :param speed_set_rad_s: output speed set points ``(n, cycles)``.
        :param record: return the end-of-cycle record ``(n, cycles, 7 + 3 * elements)``
            (see :func:`~bench_server.plant.models.bench.record`).
        :param park: P commanded ``(n, cycles)`` (default: never).
        """
        nc = cmd.shape[1]
        if cmd.shape != (self.n, nc, self.ne):
            raise BenchValueError(f"cmd must have shape (n, cycles, {self.ne}), got {cmd.shape}")
        if park is None:
            park = np.zeros((self.n, nc), dtype=np.bool_)
        for name, arr in (("pump", pump), ("enabled", enabled), ("torque_set_nm", torque_set_nm),
                          ("speed_set_rad_s", speed_set_rad_s), ("park", park)):  # fmt: skip
            if arr.shape != (self.n, nc):
                raise BenchValueError(f"{name} must have shape {(self.n, nc)}, got {arr.shape}")
        rec = np.zeros((self.n, nc if record else 0, record_width(self.ne)))
        sched = Schedule(
            np.ascontiguousarray(cmd, dtype=F64),
            np.ascontiguousarray(pump, dtype=np.bool_),
            np.ascontiguousarray(enabled, dtype=np.bool_),
            np.ascontiguousarray(torque_set_nm, dtype=F64),
            np.ascontiguousarray(speed_set_rad_s, dtype=F64),
            np.ascontiguousarray(park, dtype=np.bool_),
        )
        self._kernel(self.coeffs, self.state, sched, self.params.substeps, self.params.h_s, rec)
        return rec if record else None

    def set_params(self, params: BenchParams) -> None:
        """Change the element parameters of every bench while running (a UUT defect).

        The state is kept.

        Only the per-element and effect parameters change in place (``coeffs.actuator``,
        ``.valve``, ``.element``, ``.mu``, ``.fx``, ``.dr``, ``.eta``, ``.mu_t``, ``.park``).
        The gear train and the dynos must be the same.

        :raises BenchValueError: if the gear train differs or a table changes its length.
        """
        if params.train != self.params.train:
            raise BenchValueError("set_params cannot change the gear train")
        new = pack(params, self.mx)
        names = ("actuator", "valve", "element", "mu", "fx", "dr", "eta", "mu_t", "park")
        for name in names:
            old, arr = getattr(self.coeffs, name), getattr(new, name)
            if arr.shape != old.shape:
                raise BenchValueError(
                    f"set_params: table {name} changed shape {old.shape} -> {arr.shape}"
                )
        for name in names:
            np.copyto(getattr(self.coeffs, name), getattr(new, name))
        self.params = params

    def set_oil_set_point(self, t_c: float) -> None:
        """Change the oil conditioning's set point (degC) of every bench while running."""
        self.coeffs.fx[X_TSET] = t_c

    def step_all(self, inputs: list[PlantInputs]) -> list[PlantOutputs]:
        """Advance every bench one cycle with its own inputs; return all their outputs.

        The lockstep path of a sweep: one kernel call for ``n`` benches per cycle.
        """
        if len(inputs) != self.n:
            raise BenchValueError(f"{len(inputs)} inputs for {self.n} benches")
        n, ne = self.n, self.ne
        cmd = np.array([i.valve_command_ma for i in inputs], dtype=F64)
        if cmd.shape != (n, ne):
            raise BenchValueError(f"valve commands must be {ne} per bench, got shape {cmd.shape}")
        self.run(
            cmd.reshape(n, 1, ne),
            np.array([[i.pump_on] for i in inputs], dtype=np.bool_),
            np.array([[i.drives_enabled] for i in inputs], dtype=np.bool_),
            np.array([[i.input_torque_set_nm] for i in inputs], dtype=F64),
            np.array([[i.output_speed_set_rad_s] for i in inputs], dtype=F64),
            record=False,
            park=np.array([[i.park_request] for i in inputs], dtype=np.bool_),
        )
        return self.outputs_all()

    def outputs_all(self) -> list[PlantOutputs]:
        """Return the outputs of every bench (as :meth:`outputs`, vectorised)."""
        return self._outputs(slice(None))

    def outputs(self, b: int = 0) -> PlantOutputs:
        """Return the outputs of bench ``b`` in its present state."""
        return self._outputs(slice(b, b + 1))[0]

    def _outputs(self, rows: slice) -> list[PlantOutputs]:
        # compiled sums in a fixed order: a bench's figures do not depend on how many
        # benches are evaluated with it (a BLAS product's rounding can)
        p = self.params
        st = self.state
        q, qd, dyn = st.q[rows], st.qdot[rows], st.dyno
        j_in, j_out = p.input_dyno.inertia_kg_m2, p.output_dyno.inertia_kg_m2
        shafts = np.empty((q.shape[0], self._g_shafts.shape[0]))
        kin = np.empty(q.shape[0])
        self._slips(q, self._g_shafts, shafts)
        self._kinetic(q, self.mx.m, kin)
        env = st.env[rows]
        if p.effects.shafts.enabled:  # the torque flanges measure the shafts' torques
            t_in = env[:, N_TSIN].tolist()
            t_out = (-env[:, N_TSOUT]).tolist()
            w_dyn = env[:, [N_WDIN, N_WDOUT]].tolist()
        else:
            t_in = (dyn[rows, D_TINM] - j_in * qd[:, 0]).tolist()
            t_out = (-(dyn[rows, D_TOUTM] - j_out * qd[:, 1])).tolist()
            w_dyn = q[:, :2].tolist()
        oil, line = env[:, N_TOIL].tolist(), env[:, N_PLINE].tolist()
        sh, ke = shafts.tolist(), kin.tolist()
        ql, t, loss = q.tolist(), st.meter[rows, T_TIME].tolist(), st.meter[rows, T_LOSS].tolist()
        av, fv = st.actuator[rows], st.friction[rows]
        pres, y = av[:, :, AV_P].tolist(), fv[:, :, FV_Y].tolist()
        f, ast = fv[:, :, FV_F].tolist(), av[:, :, AV_STATE].astype(np.int64).tolist()
        state = STATES.__getitem__
        park = self._park_fields(rows) if p.park.enabled else [()] * len(t)
        return [
            PlantOutputs(  # positional: cheapest (field order of PlantOutputs)
                t[b],
                tuple(sh[b]),
                ql[b][0],
                ql[b][1],
                t_in[b],
                t_out[b],
                tuple(pres[b]),
                tuple(map(state, ast[b])),
                tuple(y[b]),
                tuple(f[b]),
                loss[b],
                ke[b],
                oil[b],
                line[b],
                w_dyn[b][0],
                w_dyn[b][1],
                *park[b],
            )
            for b in range(len(t))
        ]

    def _park_fields(self, rows: slice) -> list[tuple[Any, ...]]:
        """Return the park lock's outputs per bench (only when enabled: else the defaults)."""
        pk = self.state.park[rows]
        code = pk[:, PV_STATE].astype(np.int64).tolist()
        n, tq = pk[:, PV_RATCHETS].astype(np.int64).tolist(), pk[:, PV_TORQUE].tolist()
        blocked = (pk[:, PV_BLOCKED] != 0.0).tolist()
        engaged = int(PARK_ENGAGED)
        return [
            (PARK_STATE_NAMES[c], c == engaged, n[b], tq[b], blocked[b]) for b, c in enumerate(code)
        ]


class FastBench(BatchBench):
    """One bench on the compiled kernel: ``step(inputs) -> outputs`` per cycle."""

    def __init__(self, params: BenchParams) -> None:
        """Allocate one bench at rest."""
        super().__init__(params, 1)
        flag = np.zeros((1, 1), dtype=np.bool_)
        # one cycle's inputs, refilled by every step (no arrays built per cycle)
        self._one = Schedule(np.zeros((1, 1, self.ne)), flag, flag.copy(), np.zeros((1, 1)),
                             np.zeros((1, 1)), flag.copy())  # fmt: skip
        self._no_record = np.zeros((1, 0, record_width(self.ne)))

    def step(self, inputs: PlantInputs) -> PlantOutputs:
        """Advance one cycle; return the outputs at its end."""
        if len(inputs.valve_command_ma) != self.ne:
            raise BenchValueError(
                f"{len(inputs.valve_command_ma)} valve commands for {self.ne} elements"
            )
        u = self._one
        u.cmd[0, 0] = inputs.valve_command_ma
        u.pump[0, 0] = inputs.pump_on
        u.enabled[0, 0] = inputs.drives_enabled
        u.torque_set[0, 0] = inputs.input_torque_set_nm
        u.speed_set[0, 0] = inputs.output_speed_set_rad_s
        u.park[0, 0] = inputs.park_request
        p = self.params
        self._kernel(self.coeffs, self.state, u, p.substeps, p.h_s, self._no_record)
        return self.outputs(0)


class ReferenceBench(FastBench):
    """The readable reference: one bench running the kernel's own functions uncompiled.

    Same interface and state as :class:`FastBench`; every substep executes the Python source
    of :mod:`bench_server.plant.models` in the interpreter (numba's ``py_func`` of each
    function, see :func:`~bench_server.plant.models.pure.uncompiled`), so the compiled kernel
    and the reference cannot drift apart by a second copy of the physics.  Slow: for tests.
    """

    _run: Any = staticmethod(uncompiled(run_cycles))
    _slips: Any = staticmethod(uncompiled(slips))
    _kinetic: Any = staticmethod(uncompiled(kinetic))
