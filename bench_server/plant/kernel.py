"""Compiled fixed-step kernel of the bench plant (numba), single bench and batches.

The arithmetic mirrors :class:`bench_server.plant.bench.ReferenceBench` operation by
operation (same order of additions), so both agree to rounding; a test holds them to 1e-9.
State lives in flat arrays with a leading bench axis ``b``; parameters are packed once.

Actuator state indices 0..3 are S1..S4; friction mode 0 is STICK, 1 is SLIP.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from bench_server.plant.bench import Matrices, initial_speeds
from bench_server.plant.ports import PlantInputs, PlantOutputs

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

F64 = np.float64
STATES = ("S1", "S2", "S3", "S4")

# actuator parameter columns
A_PB, A_A0, A_DPA, A_PRSA, A_PRSD, A_D0, A_DPD, A_TGAP, A_PMAX = range(9)
A_W2PRE, A_DPRE, A_W2POST, A_DPOST = range(9, 13)
# element parameter columns
E_GEOM, E_MUS, E_AREA, E_FDRAG, E_KS = range(5)
# dyno state columns: input torque lag, output torque lag, output PI integrator, last torques
D_TIN, D_TOUT, D_XOUT, D_TINM, D_TOUTM = range(5)


@njit(cache=True)
def _slips(q: NDArray[F64], g: NDArray[F64], y: NDArray[F64]) -> None:
    """``y[b] = g q[b]`` summed in the kernel's order (a BLAS product rounds differently)."""
    for b in range(q.shape[0]):
        for k in range(g.shape[0]):
            acc = 0.0
            for j in range(g.shape[1]):
                acc += g[k, j] * q[b, j]
            y[b, k] = acc


@njit(cache=True)
def _kinetic(q: NDArray[F64], m: NDArray[F64], e: NDArray[F64]) -> None:
    """``e[b] = q[b] m q[b] / 2`` summed in a fixed order (independent of the batch size)."""
    for b in range(q.shape[0]):
        acc = 0.0
        for i in range(m.shape[0]):
            row = 0.0
            for j in range(m.shape[1]):
                row += m[i, j] * q[b, j]
            acc += q[b, i] * row
        e[b] = 0.5 * acc


@njit(cache=True, inline="always")
def _interp(xs: NDArray[F64], ys: NDArray[F64], n: int, x: float) -> float:
    if x <= xs[0]:
        return float(ys[0])
    if x >= xs[n - 1]:
        return float(ys[n - 1])
    i = 1
    while xs[i] <= x:
        i += 1
    x0, x1 = xs[i - 1], xs[i]
    y0, y1 = ys[i - 1], ys[i]
    return float(y0 + (y1 - y0) * (x - x0) / (x1 - x0))


@njit(cache=True)
def _cycle(
    nsub: int,
    b: int,
    h: float,
    act: NDArray[F64],
    vx: NDArray[F64],
    vy: NDArray[F64],
    vn: NDArray[np.int64],
    mux: NDArray[F64],
    muy: NDArray[F64],
    mun: NDArray[np.int64],
    el: NDArray[F64],
    fr: NDArray[F64],
    g: NDArray[F64],
    a_in: NDArray[F64],
    a_out: NDArray[F64],
    a_el: NDArray[F64],
    ktab: NDArray[F64],
    dp: NDArray[F64],
    q: NDArray[F64],
    qdot: NDArray[F64],
    ast: NDArray[np.int64],
    asv: NDArray[F64],
    pre: NDArray[F64],
    post: NDArray[F64],
    pres: NDArray[F64],
    mode: NDArray[np.int64],
    z: NDArray[F64],
    f: NDArray[F64],
    y: NDArray[F64],
    fn: NDArray[F64],
    dyn: NDArray[F64],
    loss: NDArray[F64],
    t: NDArray[F64],
    cmd: NDArray[F64],
    pump: bool,
    en: bool,
    tset: float,
    wset: float,
    lim: NDArray[F64],
    u: NDArray[F64],
) -> None:
    ne = act.shape[0]
    dof = q.shape[1]
    ti, ni, v0p, v0m = fr[0], fr[1], fr[2], fr[3]
    for _ in range(nsub):
        # normal forces from the actuators' present state
        for k in range(ne):
            covered = asv[b, k] >= 1.0 or ast[b, k] >= 2
            excess = pres[b, k] - act[k, A_PRSA]
            if covered and excess > 0.0:
                fn[b, k] = el[k, E_FDRAG] + el[k, E_AREA] * excess * 1e5
            else:
                fn[b, k] = el[k, E_FDRAG]
        # coupled kpki friction
        mask = 0
        for k in range(ne):
            speed = abs(y[b, k])
            if mode[b, k] == 0 and speed > v0p:
                mode[b, k] = 1
            elif mode[b, k] == 1 and speed < v0m:
                mode[b, k] = 0
            mu = el[k, E_MUS] if mode[b, k] == 0 else _interp(mux[k], muy[k], mun[k], speed)
            lim[k] = el[k, E_GEOM] * mu * fn[b, k]
            if mode[b, k] == 0:
                mask |= 1 << k
        while mask:
            sat = 0
            for k in range(ne):
                if mask >> k & 1:
                    acc = 0.0
                    for j in range(ne):
                        if mask >> j & 1:
                            acc += ktab[mask, k, j] * y[b, j]
                    u[k] = acc + z[b, k]
                    if abs(u[k]) > lim[k]:
                        sat |= 1 << k
            if sat == 0:
                break
            mask &= ~sat
        for k in range(ne):
            if mask >> k & 1:
                f[b, k] = u[k]
                dz = (u[k] - z[b, k]) / ti
            else:
                ks = el[k, E_KS]
                uk = ks * y[b, k] + z[b, k]
                lk = lim[k]
                fk = lk if uk > lk else (-lk if uk < -lk else uk)
                f[b, k] = fk
                dz = (ks * y[b, k] + (fk - uk) / ni) / ti
            z[b, k] += h * dz
        # input machine (torque control)
        t_in = dyn[b, D_TIN]
        if en:
            dem = tset
            tmax = dp[0]
            dem = tmax if dem > tmax else (-tmax if dem < -tmax else dem)
            hi = dp[2] * (dp[1] - q[b, 0])
            lo = -dp[2] * (dp[1] + q[b, 0])
            dem = hi if dem > hi else (lo if dem < lo else dem)
        else:
            dem = 0.0
        dyn[b, D_TIN] = t_in + h * (dem - t_in) / dp[3]
        # output machine (speed control)
        t_out = dyn[b, D_TOUT]
        if en:
            e = wset - q[b, 1]
            uo = dp[5] * (e + dyn[b, D_XOUT])
            tmax = dp[4]
            dem = tmax if uo > tmax else (-tmax if uo < -tmax else uo)
            dyn[b, D_XOUT] += h * (e + (dem - uo) / (dp[5] * dp[8])) / dp[6]
        else:
            dem = 0.0
            dyn[b, D_XOUT] = 0.0
        dyn[b, D_TOUT] = t_out + h * (dem - t_out) / dp[7]
        dyn[b, D_TINM] = t_in
        dyn[b, D_TOUTM] = t_out
        # actuators
        for k in range(ne):
            p_set = _interp(vx[k], vy[k], vn[k], cmd[k]) if pump else 0.0
            st = ast[b, k]
            s = asv[b, k]
            new = st
            if st == 0:
                if p_set >= act[k, A_A0]:
                    new = 1
            elif st == 1:
                if p_set >= act[k, A_PRSA] and s >= 1.0:
                    new = 2
                elif p_set < act[k, A_PRSD] and s > 0.0:
                    new = 3
                elif p_set <= act[k, A_PB] and s <= 0.0:
                    new = 0
            elif st == 2:
                if p_set < act[k, A_PRSD]:
                    new = 3
            elif p_set >= act[k, A_PRSA]:
                if s >= 1.0:
                    new = 2
                elif s > 0.0:
                    new = 1
            elif p_set < act[k, A_PRSD] and s <= 0.0:
                new = 0
            ast[b, k] = new
            if new == 1:
                s = min(1.0, s + h / act[k, A_TGAP])
            elif new == 3:
                s = max(0.0, s - h / act[k, A_TGAP])
            asv[b, k] = s
            if not pump:
                target = 0.0
            elif new == 0:
                target = act[k, A_PB]
            elif new == 1:
                target = act[k, A_A0] + act[k, A_DPA] * s
            elif new == 2:
                target = p_set
            else:
                target = act[k, A_D0] + act[k, A_DPD] * s
            ddy = act[k, A_W2PRE] * (target - pre[b, k, 0]) - act[k, A_DPRE] * pre[b, k, 1]
            pre[b, k, 0] += h * pre[b, k, 1]
            pre[b, k, 1] += h * ddy
            ddy = act[k, A_W2POST] * (target - post[b, k, 0]) - act[k, A_DPOST] * post[b, k, 1]
            post[b, k, 0] += h * post[b, k, 1]
            post[b, k, 1] += h * ddy
            pressure = (1.0 - s) * pre[b, k, 0] + s * post[b, k, 0]
            if pressure < 0.0:
                pressure = 0.0
            elif pressure > act[k, A_PMAX]:
                pressure = act[k, A_PMAX]
            pres[b, k] = pressure
        # mechanics
        for j in range(dof):
            acc = a_in[j] * t_in + a_out[j] * t_out
            for k in range(ne):
                acc -= a_el[k, j] * f[b, k]
            qdot[b, j] = acc
        lw = 0.0
        for k in range(ne):
            lw += f[b, k] * y[b, k]
        loss[b] = lw
        for j in range(dof):
            q[b, j] += h * qdot[b, j]
        t[b] += h
        for k in range(ne):
            acc = 0.0
            for j in range(dof):
                acc += g[k, j] * q[b, j]
            y[b, k] = acc


@njit(cache=True)
def run_cycles(
    nsub: int,
    h: float,
    act: NDArray[F64],
    vx: NDArray[F64],
    vy: NDArray[F64],
    vn: NDArray[np.int64],
    mux: NDArray[F64],
    muy: NDArray[F64],
    mun: NDArray[np.int64],
    el: NDArray[F64],
    fr: NDArray[F64],
    g: NDArray[F64],
    a_in: NDArray[F64],
    a_out: NDArray[F64],
    a_el: NDArray[F64],
    ktab: NDArray[F64],
    dp: NDArray[F64],
    q: NDArray[F64],
    qdot: NDArray[F64],
    ast: NDArray[np.int64],
    asv: NDArray[F64],
    pre: NDArray[F64],
    post: NDArray[F64],
    pres: NDArray[F64],
    mode: NDArray[np.int64],
    z: NDArray[F64],
    f: NDArray[F64],
    y: NDArray[F64],
    fn: NDArray[F64],
    dyn: NDArray[F64],
    loss: NDArray[F64],
    t: NDArray[F64],
    cmd: NDArray[F64],
    pump: NDArray[np.bool_],
    en: NDArray[np.bool_],
    tset: NDArray[F64],
    wset: NDArray[F64],
    rec: NDArray[F64],
) -> None:
    """Advance every bench ``b`` through ``cmd.shape[1]`` cycles of ``nsub`` substeps.

    Inputs are per bench and cycle (``cmd[b, c, k]``, ``pump[b, c]``, ...).  When ``rec`` has
    a cycle axis (``rec.shape[1] == cycles``) the end-of-cycle record is written:
    ``[w_in, w_out, qdot_in, qdot_out, T_in_m, T_out_m, loss, p_k..., y_k..., f_k...]``.
    """
    nb = q.shape[0]
    nc = cmd.shape[1]
    ne = act.shape[0]
    record = rec.shape[1] == nc and nc > 0
    lim = np.zeros(ne)
    u = np.zeros(ne)
    for b in range(nb):
        for c in range(nc):
            _cycle(
                nsub, b, h, act, vx, vy, vn, mux, muy, mun, el, fr, g, a_in, a_out, a_el,
                ktab, dp, q, qdot, ast, asv, pre, post, pres, mode, z, f, y, fn, dyn,
                loss, t, cmd[b, c], pump[b, c], en[b, c], tset[b, c], wset[b, c], lim, u,
            )  # fmt: skip
            if record:
                r = rec[b, c]
                r[0] = q[b, 0]
                r[1] = q[b, 1]
                r[2] = qdot[b, 0]
                r[3] = qdot[b, 1]
                r[4] = dyn[b, D_TINM]
                r[5] = dyn[b, D_TOUTM]
                r[6] = loss[b]
                for k in range(ne):
                    r[7 + k] = pres[b, k]
                    r[7 + ne + k] = y[b, k]
                    r[7 + 2 * ne + k] = f[b, k]


def _pad(
    tables: list[tuple[tuple[float, ...], tuple[float, ...]]],
) -> tuple[NDArray[F64], NDArray[F64], NDArray[np.int64]]:
    n = max(len(x) for x, _ in tables)
    xs = np.zeros((len(tables), n))
    ys = np.zeros((len(tables), n))
    ns = np.zeros(len(tables), dtype=np.int64)
    for k, (x, yv) in enumerate(tables):
        xs[k, : len(x)] = x
        ys[k, : len(yv)] = yv
        xs[k, len(x) :] = x[-1]
        ys[k, len(yv) :] = yv[-1]
        ns[k] = len(x)
    return xs, ys, ns


@dataclass(frozen=True)
class Packed:
    """Parameters of a :class:`BenchParams` packed into arrays for the kernel."""

    act: NDArray[F64]
    vx: NDArray[F64]
    vy: NDArray[F64]
    vn: NDArray[np.int64]
    mux: NDArray[F64]
    muy: NDArray[F64]
    mun: NDArray[np.int64]
    el: NDArray[F64]
    fr: NDArray[F64]
    g: NDArray[F64]
    a_in: NDArray[F64]
    a_out: NDArray[F64]
    a_el: NDArray[F64]
    ktab: NDArray[F64]
    dp: NDArray[F64]

    @classmethod
    def of(cls, p: BenchParams, mx: Matrices) -> Packed:
        """Pack ``p`` (with its precomputed matrices ``mx``)."""
        act = np.array(
            [
                [
                    a.p_base_bar,
                    a.p_rs_apply_bar - a.dp_rs_apply_bar,
                    a.dp_rs_apply_bar,
                    a.p_rs_apply_bar,
                    a.p_rs_release_bar,
                    a.p_rs_release_bar - a.dp_rs_release_bar,
                    a.dp_rs_release_bar,
                    a.t_gap_s,
                    a.p_max_bar,
                    a.pre_gap.omega_rad_s * a.pre_gap.omega_rad_s,
                    2.0 * a.pre_gap.damping * a.pre_gap.omega_rad_s,
                    a.post_gap.omega_rad_s * a.post_gap.omega_rad_s,
                    2.0 * a.post_gap.damping * a.post_gap.omega_rad_s,
                ]
                for a in (e.actuator for e in p.elements)
            ]
        )
        vx, vy, vn = _pad([(e.actuator.valve.x, e.actuator.valve.y) for e in p.elements])
        mux, muy, mun = _pad([(e.mu_slip.x, e.mu_slip.y) for e in p.elements])
        el = np.array(
            [
                [e.geometry_m, e.mu_static, e.piston_area_m2, e.f_drag_n, mx.k_single[k]]
                for k, e in enumerate(p.elements)
            ]
        )
        fr = p.friction
        di, do = p.input_dyno, p.output_dyno
        from bench_server.plant.dyno import OutputDyno

        dp = np.array(
            [
                di.torque_max_nm,
                di.speed_max_rad_s,
                di.speed_limiter_nm_s_rad,
                di.torque_time_constant_s,
                do.torque_max_nm,
                do.kp_nm_s_rad,
                do.ti_s,
                do.torque_time_constant_s,
                OutputDyno.NI,
            ]
        )
        return cls(
            act, vx, vy, vn, mux, muy, mun, el,
            np.array([fr.ti_s, fr.ni, fr.v0_plus_rad_s, fr.v0_minus_rad_s]),
            mx.g, mx.a_in, mx.a_out, mx.a_el, mx.k_table, dp,
        )  # fmt: skip


class BatchBench:
    """``n`` independent benches with the same parameters, stepped by the compiled kernel.

    :param params: validated bench parameters.
    :param n: number of benches.
    """

    def __init__(self, params: BenchParams, n: int = 1) -> None:
        """Allocate the state of ``n`` benches at rest."""
        if n < 1:
            raise ValueError(f"need at least one bench, got {n}")
        self.params = params
        self.mx = Matrices(params)
        self.pk = Packed.of(params, self.mx)
        self.n = n
        ne, dof = len(params.elements), params.train.dof
        self.ne = ne
        self.q = np.zeros((n, dof))
        self.qdot = np.zeros((n, dof))
        self.ast = np.zeros((n, ne), dtype=np.int64)
        self.asv = np.zeros((n, ne))
        self.pre = np.zeros((n, ne, 2))
        self.post = np.zeros((n, ne, 2))
        self.pres = np.zeros((n, ne))
        self.mode = np.zeros((n, ne), dtype=np.int64)
        self.z = np.zeros((n, ne))
        self.f = np.zeros((n, ne))
        self.y = np.zeros((n, ne))
        self.fn = np.zeros((n, ne))
        self.dyn = np.zeros((n, 5))
        self.loss = np.zeros(n)
        self.t = np.zeros(n)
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

        As ``ReferenceBench.reset``.
        """
        p = self.params
        r = slice(None) if bench is None else slice(bench, bench + 1)
        self.q[r] = initial_speeds(p, gear, w_out_rad_s)
        self.qdot[r] = 0.0
        engaged = p.train.gears[gear].elements if gear is not None else ()
        for k, e in enumerate(p.elements):
            on = e.name in engaged
            self.ast[r, k] = 2 if on else 0
            self.asv[r, k] = 1.0 if on else 0.0
            p0 = pressure_bar if on else e.actuator.p_base_bar
            self.pre[r, k] = (p0, 0.0)
            self.post[r, k] = (p0, 0.0)
            self.pres[r, k] = p0
        self.mode[r] = 0
        self.z[r] = 0.0
        self.f[r] = 0.0
        self.dyn[r] = 0.0
        self.loss[r] = 0.0
        self.t[r] = 0.0
        _slips(self.q, self.mx.g, self.y)

    def run(
        self,
        cmd: NDArray[F64],
        pump: NDArray[np.bool_],
        enabled: NDArray[np.bool_],
        torque_set_nm: NDArray[F64],
        speed_set_rad_s: NDArray[F64],
        record: bool = True,
    ) -> NDArray[F64] | None:
        """Advance all benches through a schedule of cycles.

        :param cmd: valve commands ``(n, cycles, elements)`` in mA.
        :param pump: ``(n, cycles)``; :param enabled: ``(n, cycles)``.
        :param torque_set_nm: input torque set points ``(n, cycles)``.
        :param speed_set_rad_s: output speed set points ``(n, cycles)``.
        :param record: return the end-of-cycle record ``(n, cycles, 7 + 3 * elements)``
            (see :func:`run_cycles`).
        """
        nc = cmd.shape[1]
        if cmd.shape != (self.n, nc, self.ne):
            raise ValueError(f"cmd must have shape (n, cycles, {self.ne}), got {cmd.shape}")
        for name, arr in (("pump", pump), ("enabled", enabled), ("torque_set_nm", torque_set_nm),
                          ("speed_set_rad_s", speed_set_rad_s)):  # fmt: skip
            if arr.shape != (self.n, nc):
                raise ValueError(f"{name} must have shape {(self.n, nc)}, got {arr.shape}")
        rec = np.zeros((self.n, nc if record else 0, 7 + 3 * self.ne))
        pk = self.pk
        run_cycles(
            self.params.substeps, self.params.h_s, pk.act, pk.vx, pk.vy, pk.vn, pk.mux,
            pk.muy, pk.mun, pk.el, pk.fr, pk.g, pk.a_in, pk.a_out, pk.a_el, pk.ktab, pk.dp,
            self.q, self.qdot, self.ast, self.asv, self.pre, self.post, self.pres, self.mode,
            self.z, self.f, self.y, self.fn, self.dyn, self.loss, self.t,
            np.ascontiguousarray(cmd, dtype=F64), np.ascontiguousarray(pump, dtype=np.bool_),
            np.ascontiguousarray(enabled, dtype=np.bool_),
            np.ascontiguousarray(torque_set_nm, dtype=F64),
            np.ascontiguousarray(speed_set_rad_s, dtype=F64), rec,
        )  # fmt: skip
        return rec if record else None

    def set_params(self, params: BenchParams) -> None:
        """Change the element parameters of every bench while running (a UUT defect).

        The state is kept.

        Only what :class:`Packed` holds per element changes: actuator, valve, friction
        coefficients.  The gear train and the dynos must be the same.

        :raises ValueError: if the gear train differs.
        """
        if params.train != self.params.train:
            raise ValueError("set_params cannot change the gear train")
        new = Packed.of(params, self.mx)
        for name in ("act", "vx", "vy", "vn", "mux", "muy", "mun", "el"):
            old = getattr(self.pk, name)
            arr = getattr(new, name)
            if arr.shape != old.shape:
                raise ValueError(
                    f"set_params: table {name} changed shape {old.shape} -> {arr.shape}"
                )
            np.copyto(old, arr)
        self.params = params

    def step_all(self, inputs: list[PlantInputs]) -> list[PlantOutputs]:
        """Advance every bench one cycle with its own inputs; return all their outputs.

        The lockstep path of a sweep: one kernel call for ``n`` benches per cycle.
        """
        if len(inputs) != self.n:
            raise ValueError(f"{len(inputs)} inputs for {self.n} benches")
        n, ne = self.n, self.ne
        cmd = np.array([i.valve_command_ma for i in inputs], dtype=F64)
        if cmd.shape != (n, ne):
            raise ValueError(f"valve commands must be {ne} per bench, got shape {cmd.shape}")
        self.run(
            cmd.reshape(n, 1, ne),
            np.array([[i.pump_on] for i in inputs], dtype=np.bool_),
            np.array([[i.drives_enabled] for i in inputs], dtype=np.bool_),
            np.array([[i.input_torque_set_nm] for i in inputs], dtype=F64),
            np.array([[i.output_speed_set_rad_s] for i in inputs], dtype=F64),
            record=False,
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
        q, qd = self.q[rows], self.qdot[rows]
        j_in, j_out = p.input_dyno.inertia_kg_m2, p.output_dyno.inertia_kg_m2
        shafts = np.empty((q.shape[0], self._g_shafts.shape[0]))
        kin = np.empty(q.shape[0])
        _slips(q, self._g_shafts, shafts)
        _kinetic(q, self.mx.m, kin)
        t_in = (self.dyn[rows, D_TINM] - j_in * qd[:, 0]).tolist()
        t_out = (-(self.dyn[rows, D_TOUTM] - j_out * qd[:, 1])).tolist()
        sh, ke = shafts.tolist(), kin.tolist()
        ql, t, loss = q.tolist(), self.t[rows].tolist(), self.loss[rows].tolist()
        pres, y = self.pres[rows].tolist(), self.y[rows].tolist()
        f, ast = self.f[rows].tolist(), self.ast[rows].tolist()
        state = STATES.__getitem__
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
            )
            for b in range(len(t))
        ]


class FastBench(BatchBench):
    """One bench on the compiled kernel, with the :class:`ReferenceBench` interface."""

    def __init__(self, params: BenchParams) -> None:
        """Allocate one bench at rest."""
        super().__init__(params, 1)

    def step(self, inputs: PlantInputs) -> PlantOutputs:
        """Advance one cycle; return the outputs at its end."""
        if len(inputs.valve_command_ma) != self.ne:
            raise ValueError(
                f"{len(inputs.valve_command_ma)} valve commands for {self.ne} elements"
            )
        one = np.ones((1, 1))
        self.run(
            np.asarray(inputs.valve_command_ma, dtype=F64).reshape(1, 1, self.ne),
            np.full((1, 1), inputs.pump_on),
            np.full((1, 1), inputs.drives_enabled),
            one * inputs.input_torque_set_nm,
            one * inputs.output_speed_set_rad_s,
            record=False,
        )
        return self.outputs(0)
