"""The calibration problem: candidate parameter sets -> simulated recordings -> residuals.

:class:`Problem` holds everything a worker needs (picklable: it travels once to every worker
process or Dask worker): the base configuration and transmission as full documents, the
parameter paths, and every recording on its grid.  :func:`simulate` runs candidates ``X``
``(c, n)`` against all recordings as the rows of one
:class:`~bench_server.plant.variants.VariantBench` call (``c * recordings`` rows, the
shorter recordings padded with their last inputs).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from bench_server.config.checks import physics_errors
from bench_server.config.loader import validation_error
from bench_server.config.plant import load_bench_params, load_transmission, transmission_path
from bench_server.config.schema import BenchConfig
from bench_server.core.errors import BenchValueError, ConfigError
from bench_server.fit import paths
from bench_server.fit.recording import Data, read
from bench_server.fit.spec import relative
from bench_server.plant.models.bench import Schedule
from bench_server.plant.variants import VariantBench, signal_names, signals

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import NDArray

    from bench_server.fit.spec import FitSpec
    from bench_server.plant.bench import BenchParams

F64 = np.float64


class CandidateError(BenchValueError):
    """A candidate's values make no valid configuration (the bounds allow too much)."""


@dataclass
class Problem:
    """What a fit evaluates (see the module)."""

    config_path: str | None
    config: dict[str, Any]
    transmission: dict[str, Any]
    paths: tuple[paths.Path, ...]
    labels: tuple[str, ...]
    start: NDArray[F64]
    lower: NDArray[F64]
    upper: NDArray[F64]
    data: tuple[Data, ...]
    regularisation: float = 0.0

    # -- candidates -----------------------------------------------------------------------
    def documents(self, x: NDArray[F64]) -> tuple[dict[str, Any], dict[str, Any]]:
        """Return the configuration and transmission documents with the values ``x``."""
        cfg, tc = copy.deepcopy(self.config), copy.deepcopy(self.transmission)
        for p, v in zip(self.paths, x, strict=True):
            paths.put(tc if p.doc == paths.TRANSMISSION else cfg, p, float(v))
        return cfg, tc

    def params(self, x: NDArray[F64]) -> BenchParams:
        """Return the plant's parameters with the values ``x``.

        :raises CandidateError: if they make no valid configuration.
        """
        cfg_doc, tc_doc = self.documents(x)
        values = ", ".join(f"{n} = {v:.6g}" for n, v in zip(self.labels, x, strict=True))
        try:
            cfg = BenchConfig.model_validate(cfg_doc)
        except ValidationError as err:
            field, reason = validation_error(err)
            raise CandidateError(f"{values}: {field}: {reason}") from None
        problems = physics_errors(cfg)
        if problems:
            raise CandidateError(f"{values}: {problems[0][0]}: {problems[0][1]}")
        try:
            return load_bench_params(cfg, self.config_path, tc_doc)
        except ConfigError as err:
            raise CandidateError(f"{values}: {err.field}: {err.reason}") from None

    # -- evaluation -----------------------------------------------------------------------
    def residuals(
        self, sims: list[NDArray[F64]], which: tuple[int, ...] | None = None
    ) -> NDArray[F64]:
        """Return the weighted residuals of one candidate's simulations.

        :param which: the recordings simulated (default: all).
        """
        data = self.data if which is None else [self.data[i] for i in which]
        out = [
            ((s - d.measured) / d.scale[:, None])[:, d.mask].ravel()
            for s, d in zip(sims, data, strict=True)
        ]
        return np.concatenate(out)

    def prior(self, x: NDArray[F64], which: tuple[int, ...] | None = None) -> NDArray[F64]:
        """Return the regularisation rows, ``sqrt(regularisation) * (x - start) / |start|``.

        :param which: the parameters fitted (default: all).
        """
        if self.regularisation == 0.0:
            return np.empty(0)
        i = list(range(len(x))) if which is None else list(which)
        out: NDArray[F64] = np.sqrt(self.regularisation) * (x[i] - self.start[i])
        return out / np.abs(self.start[i])


def simulate(
    problem: Problem, xs: NDArray[F64], which: tuple[int, ...] | None = None
) -> list[list[NDArray[F64]]]:
    """Simulate the recordings ``which`` (default: all) for every candidate row of ``xs``.

    :return: ``[candidate][recording]`` arrays ``(signals, cycles)``.
    """
    data = problem.data if which is None else tuple(problem.data[i] for i in which)
    cand = [problem.params(x) for x in xs]
    flat = replay([(p, d) for p in cand for d in data])
    return [flat[i * len(data) : (i + 1) * len(data)] for i in range(len(cand))]


def replay(rows: list[tuple[BenchParams, Data]]) -> list[NDArray[F64]]:
    """Replay each ``(parameters, recording)`` row's excitation, all rows in one kernel call.

    Shorter recordings are padded with their last inputs.

    :return: per row, its recording's residual signals ``(signals, cycles)``.
    """
    bench = VariantBench([p for p, _ in rows])
    nc = max(d.t.size for _, d in rows)

    def pad(a: NDArray[Any]) -> NDArray[Any]:
        if a.shape[0] == nc:
            return a
        return np.concatenate([a, np.repeat(a[-1:], nc - a.shape[0], axis=0)])

    fields = [
        [pad(a) for a in (d.cmd, d.pump, d.enabled, d.torque, d.speed, d.park)] for _, d in rows
    ]
    sched = Schedule(*(np.ascontiguousarray(np.stack([f[k] for f in fields])) for k in range(6)))
    for b, (_, d) in enumerate(rows):
        bench.reset(b, *d.start)
    rec = bench.run(sched)
    return [signals(rec[b, : d.t.size], p, d.signals) for b, (p, d) in enumerate(rows)]


def build(spec: FitSpec, spec_path: str | Path) -> Problem:
    """Read the base configuration, check every parameter, read every recording.

    :raises ConfigError: naming the spec (or a recording) file, the field and the reason.
    """
    problem = build_base(spec, spec_path)
    base = problem.params(problem.start)
    cfg = BenchConfig.model_validate(problem.config)
    src = str(spec_path)
    known = signal_names(base.train.element_names)
    data = []
    for i, rec in enumerate(spec.recordings):
        for j, r in enumerate(rec.residuals):
            if r.signal not in known:
                raise ConfigError(
                    src,
                    f"recordings[{i}].residuals[{j}].signal",
                    f"{r.signal!r} is not a plant signal ({', '.join(known)})",
                )
        data.append(read(rec, f"recordings[{i}]", relative(spec_path, rec.file), base, cfg.start))
    problem.data = tuple(data)
    names = [d.name for d in data]
    for i, d in enumerate(data):
        if d.name in names[:i]:
            raise ConfigError(src, f"recordings[{i}].name", f"{d.name!r} is given twice")
    return problem


def stages(spec: FitSpec, spec_path: str | Path, problem: Problem) -> tuple[Any, ...]:
    """Return the spec's stages as ``(parameter indices, recording indices)``.

    :raises ConfigError: for a name that is no parameter's or recording's.
    """
    names = [d.name for d in problem.data]
    out = []
    for i, st in enumerate(spec.solver.stages):
        pi: list[int] = []
        di: list[int] = []
        for what, given, known, into in (
            ("parameters", st.parameters, problem.labels, pi),
            ("recordings", st.recordings, names, di),
        ):
            for j, name in enumerate(given):
                if name not in known:
                    raise ConfigError(
                        str(spec_path),
                        f"solver.stages[{i}].{what}[{j}]",
                        f"{name!r} is not one of {', '.join(known)}",
                    )
                into.append(list(known).index(name))
        out.append((tuple(pi), tuple(di)))
    return tuple(out)


def _value(p: paths.Path, config_doc: dict[str, Any], tc_doc: dict[str, Any]) -> float:
    """Return the base value at ``p``; :raises BenchValueError: naming what is wrong."""
    own = p.keys[:2] == ("friction_characteristic", "elements") and len(p.keys) > 2
    if own and p.keys[2] not in tc_doc["gearset"]["elements"]:
        els = ", ".join(tc_doc["gearset"]["elements"])
        raise BenchValueError(f"{p.keys[2]!r} is not an element ({els})")
    return paths.get(tc_doc if p.doc == paths.TRANSMISSION else config_doc, p)


def build_base(spec: FitSpec, spec_path: str | Path) -> Problem:
    """Build the problem without its recordings: the base configuration, the parameters.

    :raises ConfigError: naming the spec file, the field and the reason.
    """
    from bench_server.config.loader import load_config

    src = str(spec_path)
    cfg_path = str(relative(spec_path, spec.config)) if spec.config is not None else None
    cfg = load_config(cfg_path)
    tc, _ = load_transmission(transmission_path(cfg, cfg_path), cfg.solver.step_s)
    config_doc = cfg.model_dump()
    tc_doc = tc.model_dump()
    parsed, start, lower, upper = [], [], [], []
    for i, prm in enumerate(spec.parameters):
        try:
            p = paths.parse(prm.path)
            value = _value(p, config_doc, tc_doc)
        except BenchValueError as err:
            raise ConfigError(src, f"parameters[{i}].path", str(err)) from None
        s = value if prm.start is None else prm.start
        if not prm.lower <= s <= prm.upper:
            raise ConfigError(
                src,
                f"parameters[{i}].start",
                f"{s:g} (the configuration's "
                f"value) is outside the bounds [{prm.lower:g}, {prm.upper:g}]",
            )
        if s == 0.0:
            raise ConfigError(
                src,
                f"parameters[{i}].start",
                "0 cannot scale the fit: start from a value beside it",
            )
        parsed.append(p)
        start.append(s)
        lower.append(prm.lower)
        upper.append(prm.upper)
    problem = Problem(
        cfg_path,
        config_doc,
        tc_doc,
        tuple(parsed),
        tuple(p.label for p in spec.parameters),
        np.array(start),
        np.array(lower),
        np.array(upper),
        (),
        spec.solver.regularisation,
    )
    try:
        problem.params(problem.start)
    except CandidateError as err:
        raise ConfigError(src, "parameters", f"the start values: {err}") from None
    return problem
