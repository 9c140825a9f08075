"""The fault layer: which impairments are active, decided once per cycle (sans-I/O).

:class:`FaultLayer` holds the run's impairments (from the schedule and injected live) and
steps their life cycle on the simulated time of the cycle: *pending* until ``start_s`` has
passed and the ``when`` trigger holds, *active* until ``stop_s``, ``duration_s``, the
``until`` trigger or a ``comm_clear``, then *ended* (once; a fault does not restart).
Transports ask :meth:`FaultLayer.active` for the active impairments of their endpoint, and
draw each decision from the impairment's own seeded generator (:meth:`Impairment.hit`,
:meth:`Impairment.delay_ns`), so the same seed and the same traffic give the same run.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench_server.config.faults import PROBABILISTIC, UNDIRECTED, parse_trigger
from bench_server.faults.models import Delay, Loss, rng

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

    from bench_server.config.faults import FaultConfig

_OPS: dict[str, Callable[[Any, Any], bool]] = {
    "==": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le,
    ">": operator.gt, ">=": operator.ge,
}  # fmt: skip


def holds(trigger: tuple[str, str, str | float], signal: Callable[[str], Any]) -> bool:
    """Whether ``trigger`` (from :func:`parse_trigger`) holds for the signals now."""
    name, op, value = trigger
    v = signal(name)
    if isinstance(value, float):
        return _OPS[op](float(v), value)
    return _OPS[op](str(v), value)


@dataclass
class Impairment:
    """One fault of the run and its state.

    :attr hits: messages (requests, frames) it acted on.
    """

    spec: FaultConfig
    name: str
    index: int
    g: np.random.Generator
    t_offset_s: float = 0.0  # live faults: their times count from the injection
    state: str = "pending"
    t_start_s: float | None = None
    t_end_s: float | None = None
    hits: int = 0
    delay: Delay | None = None
    loss: Loss | None = None
    when: tuple[str, str, str | float] | None = None
    until: tuple[str, str, str | float] | None = None
    memo: dict[Any, Any] = field(default_factory=dict)  # per-transport state (frozen counter)

    def __post_init__(self) -> None:
        s = self.spec
        if s.kind == "delay":
            h = s.histogram
            self.delay = Delay(
                s.delay_ms, s.jitter, s.jitter_ms,
                tuple(h.edges_ms) if h else (), tuple(h.counts) if h else (),
            )  # fmt: skip
        if s.kind in PROBABILISTIC:
            b = s.burst
            ge = (b.p_gb, b.p_bg, b.loss_good, b.loss_bad) if b else None
            self.loss = Loss(s.probability, ge)
        self.when = parse_trigger(s.when) if s.when else None
        self.until = parse_trigger(s.until) if s.until else None

    @property
    def kind(self) -> str:
        """The fault's kind."""
        return self.spec.kind

    def acts(self, direction: str, frame_id: int | None = None) -> bool:
        """Whether it acts on a message going ``direction`` (``to_client``/``to_bench``)."""
        s = self.spec
        if s.kind not in UNDIRECTED and s.direction not in (direction, "both"):
            return False
        return frame_id is None or s.frame_ids is None or frame_id in s.frame_ids

    def hit(self) -> bool:
        """Draw whether it acts on this message (probabilistic kinds); count it."""
        hit = self.loss.lost(self.g) if self.loss is not None else True
        self.hits += hit
        return hit

    def delay_ns(self) -> int:
        """Draw this message's delay; count it."""
        assert self.delay is not None
        self.hits += 1
        return self.delay.sample_ns(self.g)

    def describe(self) -> dict[str, Any]:
        """Return the fault's settings and state (status reply, event log)."""
        s = self.spec.model_dump(exclude_none=True, exclude_defaults=True)
        return {
            "name": self.name, "endpoint": self.spec.endpoint, "kind": self.spec.kind,
            "state": self.state, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
            "hits": self.hits, "settings": s,
        }  # fmt: skip


class FaultLayer:
    """The run's impairments and their schedule.

    :param faults: the schedule's faults, in order (their index seeds their generator).
    :param seed: the run's seed.
    """

    def __init__(self, faults: list[FaultConfig], seed: int = 0) -> None:
        """Make every fault pending."""
        self.seed = seed
        self.faults: list[Impairment] = []
        self._active: dict[str, tuple[Impairment, ...]] = {}
        for spec in faults:
            self.add(spec)

    def _unique(self, label: str) -> str:
        names = {f.name for f in self.faults}
        if label not in names:
            return label
        n = 2
        while f"{label}.{n}" in names:
            n += 1
        return f"{label}.{n}"

    def add(self, spec: FaultConfig, t_now_s: float = 0.0) -> Impairment:
        """Add a fault; its times count from ``t_now_s`` (0 for the schedule's)."""
        imp = Impairment(
            spec, self._unique(spec.label), len(self.faults), rng(self.seed, len(self.faults)),
            t_offset_s=t_now_s,
        )  # fmt: skip
        self.faults.append(imp)
        return imp

    def clear(self, name: str) -> list[Impairment]:
        """Mark the fault ``name`` (``*``: every one) to end at the next :meth:`update`."""
        hit = [f for f in self.faults if name in ("*", f.name) and f.state != "ended"]
        for f in hit:
            f.memo["clear"] = True
        return hit

    def active(self, endpoint: str) -> tuple[Impairment, ...]:
        """Return the active impairments of ``endpoint`` (mostly an empty tuple)."""
        return self._active.get(endpoint, ())

    def update(self, t_s: float, signal: Callable[[str], Any]) -> list[tuple[str, Impairment]]:
        """Start and end faults at simulated time ``t_s``.

        :param signal: the value of a trigger signal by name (asked only when needed).
        :return: the transitions, ``("fault_start" | "fault_end", fault)``, in order.
        """
        out: list[tuple[str, Impairment]] = []
        for f in self.faults:
            if f.state == "ended":
                continue
            s = f.spec
            if f.state == "pending":
                if f.memo.get("clear"):
                    f.state = "ended"
                    continue
                if t_s + 1e-9 < f.t_offset_s + s.start_s:
                    continue
                if f.when is not None and not holds(f.when, signal):
                    continue
                f.state, f.t_start_s = "active", t_s
                out.append(("fault_start", f))
            if f.state == "active":
                assert f.t_start_s is not None
                end = bool(f.memo.get("clear"))
                if s.stop_s is not None:
                    end |= t_s + 1e-9 >= f.t_offset_s + s.stop_s
                if s.duration_s is not None:
                    end |= t_s + 1e-9 >= f.t_start_s + s.duration_s
                if f.until is not None and not end and (f.t_start_s < t_s):
                    end = holds(f.until, signal)
                if end:
                    f.state, f.t_end_s = "ended", t_s
                    out.append(("fault_end", f))
        if out:
            act: dict[str, list[Impairment]] = {}
            for f in self.faults:
                if f.state == "active":
                    act.setdefault(f.spec.endpoint, []).append(f)
            self._active = {k: tuple(v) for k, v in act.items()}
        return out

    @property
    def pending(self) -> bool:
        """Whether any fault has yet to start or end (the cycle then calls :meth:`update`)."""
        return any(f.state != "ended" for f in self.faults)

    def status(self) -> dict[str, Any]:
        """Seed and every fault's settings and state."""
        return {"seed": self.seed, "faults": [f.describe() for f in self.faults]}
