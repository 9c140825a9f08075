"""Many variants in lockstep: one station (PLC, TCU, UDS) per variant, one kernel call per cycle.

Each variant gets its own :class:`~bench_server.station.Station`, without endpoints; their
plants are the rows of one :class:`~bench_server.plant.kernel.BatchBench`.  A cycle is, for
every station, the first half of its cycle (:meth:`Station.control`), then one kernel call
for all plants, then the second half (:meth:`Station.finish`) -- the same order and code as
``bench-server run``, on a virtual clock.  The procedure talks to the station through its
ports only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from bench_server.config.station import build_matrix, station_parts
from bench_server.core.errors import BenchError, BenchValueError
from bench_server.plant.kernel import BatchBench
from bench_server.plant.models.effects import X_TSET
from bench_server.station import Station
from bench_server.sweep.overlap import OverlapUpshift
from bench_server.sweep.overlap_timed import OverlapUpshiftTimed
from bench_server.sweep.shift_params import defects_of

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams
    from bench_server.plant.ports import PlantInputs, PlantOutputs


class _Row:
    """The plant of one server: row ``b`` of the shared batch (stepped by :func:`run_chunk`)."""

    def __init__(self, batch: BatchBench, b: int) -> None:
        self.batch, self.b = batch, b

    def reset(self, gear: str | None, w_out_rad_s: float, pressure_bar: float) -> None:
        self.batch.reset(gear, w_out_rad_s, pressure_bar, bench=self.b)

    def set_params(self, params: BenchParams) -> None:
        # one unit under test for the whole sweep: every row asks for the same elements
        old = self.batch.params
        if (params.elements, params.effects, params.park) != (old.elements, old.effects, old.park):
            self.batch.set_params(params)

    def set_oil_set_point(self, t_c: float) -> None:
        # one oil conditioning for the whole batch: a sweep's rows cannot differ in it
        if t_c != self.batch.coeffs.fx[X_TSET]:
            if self.batch.n > 1:
                raise BenchError("a sweep's benches share one oil set point")
            self.batch.set_oil_set_point(t_c)

    def step(self, inputs: PlantInputs) -> PlantOutputs:
        raise BenchError("a sweep's plants are stepped together by run_chunk")


def with_defects(cfg: BenchConfig, factors: dict[str, float]) -> BenchConfig:
    """``cfg`` with the defect factors ``{"<kind>.<element>": factor}`` in its ``[uut]``.

    A factor replaces a configured defect of the same kind and element.
    """
    if not factors:
        return cfg
    from bench_server.config.server import DefectConfig

    pairs = {tuple(k.split(".", 1)): f for k, f in factors.items()}  # (kind, element)
    keep = tuple(d for d in cfg.uut.defects if (d.kind, d.element) not in pairs)
    new = tuple(
        DefectConfig.model_validate({"kind": kind, "element": el, "factor": f})
        for (kind, el), f in pairs.items()
    )
    return cfg.model_copy(update={"uut": cfg.uut.model_copy(update={"defects": keep + new})})


@dataclass(frozen=True, slots=True)
class Shift:
    """Which shift the procedure runs, and how it is timed (``routine`` or ``timed``)."""

    from_gear: str = "3"
    to_gear: str = "4"
    procedure: str = "routine"


def run_chunk(
    cfg: BenchConfig,
    params: BenchParams,
    shift: Shift,
    variants: list[tuple[int, dict[str, float]]],
    traces: frozenset[int] = frozenset(),
) -> list[dict[str, Any]]:
    """Run ``(index, parameters)`` variants in lockstep; return their result rows.

    :param traces: indices whose per-cycle trace is kept (``row["trace"]``).
    """
    n = len(variants)
    if n == 0:
        return []
    defects = defects_of(variants[0][1])
    if any(defects_of(v) != defects for _, v in variants):
        raise BenchValueError("the variants of a chunk must have the same defect factors")
    cfg = with_defects(cfg, defects)
    batch = BatchBench(params, n)
    parts = station_parts(cfg, params, _Row(batch, 0))  # read the configuration once
    timed = shift.procedure == "timed"
    # the timed procedure talks CAN: every station gets its own matrix (its receive state)
    servers = [
        Station(
            replace(parts, plant=_Row(batch, b), matrix=build_matrix(cfg, params, None))
            if timed
            else replace(parts, plant=_Row(batch, b))
        )
        for b in range(n)
    ]
    kind = OverlapUpshiftTimed if timed else OverlapUpshift
    procs = [
        kind.with_defaults(
            v, from_gear=shift.from_gear, to_gear=shift.to_gear,
            key_mask=cfg.uds.key_mask, keep_trace=i in traces,
        )
        for i, v in variants
    ]  # fmt: skip
    for s, p in zip(servers, procs, strict=True):
        p.begin(s)
    active = list(range(n))
    k = 0
    rows: dict[int, dict[str, Any]] = {}

    def finish(b: int, error: str = "") -> None:
        p = procs[b]
        if error:  # this variant failed (e.g. its plant diverged); the others go on
            p.error = error
        rows[b] = {**p.result(servers[b], variants[b][0]), **defects}
        if p.keep_trace:
            rows[b]["trace"] = p.trace

    while active:
        ok = []
        for b in active:
            try:
                procs[b].before_cycle(servers[b])
                servers[b].control()
                ok.append(b)
            except Exception as err:
                finish(b, f"{type(err).__name__}: {err}")
        # finished variants keep stepping with their last inputs (their rows are not read)
        outs = batch.step_all([s.inputs for s in servers])
        active = []
        for b in ok:
            s, p = servers[b], procs[b]
            try:
                s.plant_done(outs[b], k)
                s.finish()
                p.after_cycle(s)
            except Exception as err:
                finish(b, f"{type(err).__name__}: {err}")
                continue
            if p.done(s):
                finish(b)
            else:
                active.append(b)
        k += 1
    return [rows[b] for b in range(n)]
