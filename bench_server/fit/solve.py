"""The fit: scipy.optimize.least_squares over the parameters, a Jacobian as one batch.

The solver works on the values scaled by their start (``u = x / |start|``), within the
bounds (trust-region reflective).  The residual function is one candidate; the Jacobian's
columns are forward differences (relative step, backward at an upper bound), all columns
evaluated as the rows of one batch (:meth:`~bench_server.fit.pool.Pool.simulate`).  The
spec's stages run first; the final fit of everything runs once per entry of
``diff_steps``, each from the last: the plant switches at whole substeps, so the cost is a
staircase under a smooth bowl; a large step sees the bowl, the finer ones walk the stairs.
CMA-ES (pycma) may search around the result afterwards, a generation per batch.

Every candidate evaluated is compared with the best so far, so an interrupted fit (Ctrl-C,
SIGTERM) ends with its best candidate.  The statistics at the end, from the Jacobian at the
result with the largest step: ``cov = s^2 (J^T J)^+`` with ``s^2 = sum(r^2) / (m - n)``;
each parameter's resolution (:meth:`Fit._resolution`: how closely the rough cost can place
it) is added to its variance; the correlations; and a flag for each parameter the data
cannot identify (its relative standard error above ``identifiable_rel_stderr``, or a
correlation above ``identifiable_max_corr`` in magnitude, or a singular Jacobian).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import NDArray

    from bench_server.fit.pool import Pool
    from bench_server.fit.problem import Problem
    from bench_server.fit.spec import Solver

F64 = np.float64
#: two-sided 95 % quantile of the normal distribution (m - n is in the thousands)
Z95 = 1.959963984540054
#: CMA-ES's initial step, in statistical standard errors
CMA_SIGMA = 3.0
#: the resolution scan: +-SPAN statistical standard errors in SCAN points each side
SPAN, SCAN = 20.0, 6


@dataclass
class Best:
    """The best candidate so far: its values, cost and simulations."""

    x: NDArray[F64]
    cost: float = float("inf")
    sims: list[NDArray[F64]] = field(default_factory=list)


Stage = tuple[tuple[int, ...], tuple[int, ...]]  # (parameter indices, recording indices)


class Fit:
    """One calibration run (see the module); :meth:`run` returns the result dictionary.

    :param stages: ``(parameters, recordings)`` fitted before the final stage (all of both),
        each from the values the stages before it left.
    """

    def __init__(
        self, problem: Problem, pool: Pool, solver: Solver, stages: tuple[Stage, ...] = ()
    ) -> None:
        """Nothing runs yet."""
        self.p, self.pool, self.solver = problem, pool, solver
        n, nr = len(problem.start), len(problem.data)
        self.stages = (*stages, (tuple(range(n)), tuple(range(nr))))
        self.scale = np.abs(problem.start)
        self.x = problem.start.copy()
        self.evaluations = 0
        self.jacobians = 0
        self.best = Best(problem.start.copy())
        self.first: Best | None = None
        self._stage: Stage = self.stages[-1]
        self._cache: dict[bytes, NDArray[F64]] = {}
        self._diff_step = solver.diff_steps[-1]
        self._stats_at: tuple[bytes, NDArray[F64]] | None = None  # (x, its _stats_jac)
        self.progress: Callable[[Fit], None] | None = None

    # -- evaluation -----------------------------------------------------------------------
    def _candidates(self, us: NDArray[F64]) -> NDArray[F64]:
        pi = list(self._stage[0])
        xs = np.tile(self.x, (len(us), 1))
        xs[:, pi] = us * self.scale[pi]
        return xs

    def _evaluate(self, us: NDArray[F64]) -> list[NDArray[F64]]:
        pi, di = self._stage
        xs = self._candidates(us)
        sims = self.pool.simulate(xs, di)
        out = []
        for x, s in zip(xs, sims, strict=True):
            r = np.concatenate([self.p.residuals(s, di), self.p.prior(x, pi)])
            cost = 0.5 * float(r @ r)
            self.evaluations += 1
            if cost < self.best.cost:
                self.best = Best(x.copy(), cost, s)
            out.append(r)
        if self.progress is not None:
            self.progress(self)
        return out

    def _fun(self, u: NDArray[F64]) -> NDArray[F64]:
        key = u.tobytes()
        if key not in self._cache:
            self._cache = {key: self._evaluate(u[None, :])[0]}
        return self._cache[key]

    def _jac(self, u: NDArray[F64]) -> NDArray[F64]:
        self.jacobians += 1
        pi = list(self._stage[0])
        step = self._diff_step * np.maximum(1.0, np.abs(u))
        steps = np.where(u + step > self.p.upper[pi] / self.scale[pi], -step, step)
        cols = u[None, :] + np.diag(steps)
        key = u.tobytes()
        if key in self._cache:
            r0, rs = self._cache[key], self._evaluate(cols)
        else:
            got = self._evaluate(np.vstack([u[None, :], cols]))
            r0, rs = got[0], got[1:]
            self._cache = {key: r0}
        return np.stack([(r - r0) / h for r, h in zip(rs, steps, strict=True)], axis=1)

    def _solve(self, stage: Stage, diff_step: float) -> str:
        p, sv = self.p, self.solver
        self._diff_step = diff_step
        self._stage, self._cache = stage, {}
        pi = list(stage[0])
        self.best = Best(self.x.copy())
        sc = self.scale[pi]
        res = least_squares(
            self._fun,
            self.x[pi] / sc,
            jac=self._jac,
            bounds=(p.lower[pi] / sc, p.upper[pi] / sc),
            method="trf",
            x_scale=1.0,
            ftol=sv.ftol,
            xtol=sv.xtol,
            gtol=sv.gtol,
            max_nfev=sv.max_evaluations,
        )
        self.x = self.best.x.copy()  # the best candidate evaluated, a column's included
        return str(res.message)

    # -- the run --------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fit; return the result (interrupted: the best candidate so far, and why)."""
        t0 = time.perf_counter()
        n = len(self.x)
        interrupted, messages, cov_move = False, [], np.zeros((n, n))
        try:
            self._stage = self.stages[-1]  # the start's residuals, for "before"
            self._evaluate((self.x / self.scale)[None, :])
            self.first = self.best
            steps = self.solver.diff_steps
            for stage in self.stages[:-1]:
                messages.append(self._solve(stage, steps[0]))
            for step in steps:  # the final stage: the steps ever finer, each from the last
                messages.append(f"diff_step {step:g}: {self._solve(self.stages[-1], step)}")
            if self.solver.cma_evaluations > 0:
                cov_move = self._cma(self._stats_jac())
                messages.append(f"CMA-ES: {self.solver.cma_evaluations} candidates at most")
        except KeyboardInterrupt:
            interrupted = True
            messages.append("interrupted: the best candidate so far")
            self.x = self.best.x.copy()
        if self._stage != self.stages[-1] or interrupted:  # the final stage's best
            self._stage = self.stages[-1]
            self.best = Best(self.x.copy())
            self._evaluate((self.x / self.scale)[None, :])
        out = self._statistics(self._stats_jac(), cov_move)
        wall = time.perf_counter() - t0
        out.update(
            interrupted=interrupted,
            message="; ".join(messages),
            wall_s=wall,
            evaluations=self.evaluations,
            jacobians=self.jacobians,
            evaluations_per_s=self.evaluations / wall if wall > 0 else None,
        )
        return out

    def _stats_jac(self) -> NDArray[F64]:
        """Return the Jacobian at the result in the parameters' units, with the largest step.

        The finer steps measure the cost's steps at whole substeps, not its slope.  Asked
        again at the same ``x`` (CMA-ES found nothing better), the last one is returned.
        """
        key = self.x.tobytes()
        if self._stats_at is not None and self._stats_at[0] == key:
            return self._stats_at[1]
        self._stage, self._cache = self.stages[-1], {}
        self._diff_step = self.solver.diff_steps[0]
        here = self.best
        jac = self._jac(self.x / self.scale) / self.scale[None, :]
        self.best = here
        self._stats_at = (key, jac)
        return jac

    def _cma(self, jac: NDArray[F64]) -> NDArray[F64]:
        """CMA-ES (pycma) around the result, each generation one batch of candidates.

        The search runs in units of the statistical standard errors around the result
        (``sigma0`` = ``CMA_SIGMA`` of them) for at most ``solver.cma_evaluations`` candidates;
        the plant's whole-substep switching makes the cost rough at that scale, which stops
        the trust region but not an evolution strategy.

        :return: the covariance of CMA-ES's last distribution (how widely it still
            searched: the resolution of the rough cost).
        """
        import cma

        n = len(self.x)
        se, _inv = self._stat_se(jac)
        se = np.where(se > 0, se, 1e-6 * self.scale)
        x0 = self.x.copy()
        lo, hi = (self.p.lower - x0) / se, (self.p.upper - x0) / se
        es = cma.CMAEvolutionStrategy(
            np.zeros(n),
            CMA_SIGMA,
            {
                "bounds": [lo.tolist(), hi.tolist()],
                "maxfevals": self.solver.cma_evaluations,
                "seed": 1,
                "verbose": -9,
                "tolfun": 0.0,
                "tolx": 1e-3,
            },
        )
        self._stage = self.stages[-1]
        while not es.stop():
            zs = np.array(es.ask())
            rs = self._evaluate((x0 + zs * se) / self.scale)
            es.tell(list(zs), [0.5 * float(r @ r) for r in rs])
        self.x = self.best.x.copy()
        cov: NDArray[F64] = np.asarray(es.C, dtype=F64) * float(es.sigma) ** 2
        return cov * np.outer(se, se)

    def _resolution(self, se: NDArray[F64]) -> NDArray[F64]:
        """How closely the rough cost can place each parameter (see the module).

        Each parameter alone is scanned over ``+-SPAN`` statistical standard errors
        (``2 SCAN + 1`` points, one batch for all); a parabola is fitted to the cost.  The
        resolution is the distance over which the parabola rises by the RMS of the cost
        about it: values closer than that differ by less than the cost's own steps.
        """
        n = len(self.x)
        k = np.arange(-SCAN, SCAN + 1)
        h = np.maximum(SPAN * se / SCAN, 1e-9 * self.scale)
        xs = np.tile(self.x, (n * k.size, 1))
        for i in range(n):
            xs[i * k.size : (i + 1) * k.size, i] += k * h[i]
        xs = np.clip(xs, self.p.lower, self.p.upper)
        sims = self.pool.simulate(xs)
        self.evaluations += len(xs)
        cost = np.array([0.5 * float(r @ r) for r in (self.p.residuals(s) for s in sims)])
        out = np.empty(n)
        for i in range(n):
            rows = slice(i * k.size, (i + 1) * k.size)
            kk, c = (xs[rows, i] - self.x[i]) / h[i], cost[rows]
            coef = np.polyfit(kk, c, 2)
            rough = float(np.sqrt(np.mean((np.polyval(coef, kk) - c) ** 2)))
            out[i] = np.sqrt(rough / coef[0]) * h[i] if coef[0] > 0 else SCAN * h[i]
        return out

    def _stat_se(self, jac: NDArray[F64]) -> tuple[NDArray[F64], NDArray[F64]]:
        """Statistical standard errors and ``(J^T J)^+`` of the data's rows of ``jac``."""
        n_data = sum(int(d.mask.sum()) * len(d.signals) for d in self.p.data)
        jd = jac[:n_data]
        _, sing, vt = np.linalg.svd(jd, full_matrices=False)
        keep = sing > sing[0] * 1e-10 if sing.size else sing.astype(bool)
        inv = (vt[keep].T / sing[keep] ** 2) @ vt[keep]
        r = np.concatenate([self.p.residuals(self.best.sims)])
        s2 = float(r @ r) / max(1, n_data - len(self.x))
        return np.sqrt(np.clip(np.diag(s2 * inv), 0.0, None)), inv

    def _statistics(self, jac: NDArray[F64], cov_move: NDArray[F64]) -> dict[str, Any]:
        p, sv, best = self.p, self.solver, self.best
        first = self.first or best
        n_data = sum(int(d.mask.sum()) * len(d.signals) for d in p.data)
        se_stat, inv = self._stat_se(jac)
        s2 = float(np.max(se_stat**2 / np.maximum(np.diag(inv), 1e-300), initial=0.0))
        keep = np.linalg.svd(jac[:n_data], compute_uv=False)
        singular = bool(keep.size and keep[-1] <= keep[0] * 1e-10)
        res = self._resolution(se_stat)
        if cov_move.any():  # CMA-ES's last distribution, where it is the wider
            res = np.maximum(res, np.sqrt(np.clip(np.diag(cov_move), 0.0, None)))
        cov = s2 * inv + np.diag(res**2)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(se, se)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        params = {}
        for i, lab in enumerate(p.labels):
            x = float(best.x[i])
            rel = float(se[i] / abs(x)) if x != 0 else float("inf")
            others = [abs(corr[i, j]) for j in range(len(p.labels)) if j != i]
            worst = max(others, default=0.0)
            why = []
            if singular and se_stat[i] == 0.0:
                why.append("the data do not constrain it (singular Jacobian)")
            if rel > sv.identifiable_rel_stderr:
                why.append(f"relative standard error {rel:.3g} > {sv.identifiable_rel_stderr:g}")
            if worst > sv.identifiable_max_corr:
                j = int(
                    np.argmax([abs(corr[i, k]) if k != i else 0.0 for k in range(len(p.labels))])
                )
                why.append(f"correlation {corr[i, j]:+.3f} with {p.labels[j]}")
            params[lab] = {
                "path": p.paths[i].text,
                "start": float(p.start[i]),
                "fitted": x,
                "stderr": float(se[i]),
                "stderr_statistical": float(se_stat[i]),
                "resolution": float(res[i]),
                "rel_stderr": rel,
                "ci95": [x - Z95 * float(se[i]), x + Z95 * float(se[i])],
                "lower": float(p.lower[i]),
                "upper": float(p.upper[i]),
                "at_bound": bool(np.isclose(x, p.lower[i]) or np.isclose(x, p.upper[i])),
                "identifiable": not why,
                "not_identifiable_because": why,
            }
        rms = {}
        for d, s0, s1 in zip(p.data, first.sims, best.sims, strict=True):
            rms[d.name] = {
                sig: {
                    "before": _rms(s0[k] - d.measured[k], d.mask),
                    "after": _rms(s1[k] - d.measured[k], d.mask),
                }
                for k, sig in enumerate(d.signals)
            }
        return {
            "parameters": params,
            "correlations": {"names": list(p.labels), "matrix": corr.round(4).tolist()},
            "rms": rms,
            "cost_before": first.cost,
            "cost_after": best.cost,
            "rms_ratio": float(np.sqrt(best.cost / first.cost)) if first.cost > 0 else None,
            "residuals": n_data,
            "sigma": float(np.sqrt(s2)),
        }


def _rms(e: NDArray[F64], mask: NDArray[np.bool_]) -> float:
    v = e[mask]
    return float(np.sqrt(np.mean(v * v)))
