"""The automation's timing from an event log (``bench-server audit``), sans I/O.

The event log (:mod:`bench_server.io.events`) holds every command the bench took and every
event it raised, stamped with the station's time.  From it:

* ``heartbeat``: the periods between writes of the ``heartbeat`` tag, and their jitter
  (|period - p50|); a gap longer than the heartbeat timeout is an absence, not a period;
* ``pairs``: intervals from each occurrence of one command to the next occurrence of another
  (at or after it, within :data:`WINDOW_S`); built in (:func:`overlaps`): ``apply_to_release``,
  from an element's apply (its pressure command from 0 to above 0) to the release of another
  that was applied then (the realised tau of the paper's overlap shift), and
  ``release_to_apply``, the other order;
* ``reactions``: from each bench event to the automation's next command after it (writes of
  ``heartbeat`` are beats, not reactions, and do not count);
* ``commands`` (counts) and ``faults`` (communication faults, start and end).

A pattern is ``KIND:NAME[:up|:down|=VALUE]``: ``write:heartbeat``, ``event:at_speed``,
``can_cmd:pressure_bar.K81:down``, ``can_cmd:park_request=1``, ``uds:0x31``.  NAME is the tag
(``write``), the signal (``can_cmd``), the service id (``uds``), else the ``name`` field; ``*``
is any.  ``up``/``down``: the value rose/fell against the same name's previous value (CAN and
writes share the names); ``=VALUE``: the value (``uds``: the response's first byte) equals it.
"""

from __future__ import annotations

import bisect
import itertools
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Sequence

VERSION = 1
#: longest interval of a pair
WINDOW_S = 5.0
COMMANDS = ("write", "can_cmd", "uds")
_NAME_FIELD = {"write": "tag", "can_cmd": "signal", "uds": "sid"}
_VALUE_FIELD = {"uds": "response"}
_PRESSURE = "pressure_bar."


def read_events(lines: Iterable[str], source: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Parse an event log's lines; return its header and its entries, in order.

    A last line without its newline (a crash mid-write) is dropped.

    :raises BenchValueError: naming ``source``, if it is not an event log of this version.
    """
    text = list(lines)
    if text and not text[-1].endswith("\n"):
        text.pop()
    if not text:
        raise BenchValueError(f"{source}: empty, not a bench-server event log")
    rows: list[dict[str, Any]] = []
    for i, raw in enumerate(text, 1):
        try:
            row = json.loads(raw)
        except ValueError:
            raise BenchValueError(f"{source}: line {i} is not JSON") from None
        if not isinstance(row, dict) or "kind" not in row or (i > 1 and "t_s" not in row):
            raise BenchValueError(f"{source}: line {i} is not an event log entry")
        rows.append(row)
    head = rows[0]
    if head["kind"] != "header":
        raise BenchValueError(f"{source}: no header line, not a bench-server event log")
    if head.get("version") != VERSION:
        raise BenchValueError(f"{source}: unsupported event log version {head.get('version')!r}")
    return head, rows[1:]


@dataclass(frozen=True, slots=True)
class Pattern:
    """Which entries an end of a pair matches (see the module)."""

    kind: str
    name: str
    edge: str | None = None
    value: str | None = None

    @classmethod
    def parse(cls, text: str) -> Pattern:
        """Parse ``KIND:NAME[:up|:down|=VALUE]``.

        :raises BenchValueError: naming the pattern.
        """
        kind, sep, rest = text.partition(":")
        if not sep or not kind or not rest:
            raise BenchValueError(f"pattern {text!r}: not KIND:NAME[:up|:down|=VALUE]")
        edge = value = None
        for e in ("up", "down"):
            if rest.endswith(f":{e}"):
                rest, edge = rest[: -len(e) - 1], e
        if edge is None and "=" in rest:
            rest, _, value = rest.rpartition("=")
            rest = rest.removesuffix(":")
        if not rest or (edge is not None and kind not in ("write", "can_cmd")):
            raise BenchValueError(f"pattern {text!r}: up/down only for write and can_cmd")
        if kind == "uds" and rest != "*":
            try:
                rest = str(int(rest, 0))
            except ValueError:
                raise BenchValueError(f"pattern {text!r}: the service id like 0x31") from None
        return cls(kind, rest, edge, value)

    def matches(self, row: dict[str, Any], move: str | None) -> bool:
        """Whether ``row`` (whose value moved ``move``: up, down or None) is one of these."""
        if row["kind"] != self.kind:
            return False
        if self.name != "*" and str(row.get(_NAME_FIELD.get(self.kind, "name"))) != self.name:
            return False
        if self.edge is not None and move != self.edge:
            return False
        if self.value is None:
            return True
        return _same(row.get(_VALUE_FIELD.get(self.kind, "value")), self.value)


def _same(v: Any, want: str) -> bool:
    """Whether ``v`` is ``want``: as numbers (``1``, ``1.0``, ``0x71``) if both are, else text."""
    if isinstance(v, int | float):
        try:
            return float(v) == float(int(want, 0) if want.lower().startswith("0x") else want)
        except ValueError:
            pass
    return str(v) == want


def moves(rows: Sequence[dict[str, Any]]) -> list[str | None]:
    """Per entry: ``up``/``down`` if a write or CAN command changed its name's value, else None."""
    last: dict[Any, Any] = {}
    out: list[str | None] = []
    for row in rows:
        move = None
        kind = row["kind"]
        if kind in ("write", "can_cmd"):
            name, v = row.get(_NAME_FIELD[kind]), row.get("value")
            prev = last.get(name)
            if isinstance(prev, int | float) and isinstance(v, int | float):
                move = "up" if v > prev else "down" if v < prev else None
            last[name] = v
        out.append(move)
    return out


def stats_ms(values_ms: Sequence[float], keys: Sequence[str]) -> dict[str, float | None]:
    """Return the named statistics (p50, p99, min, max, mean, std) of millisecond values."""
    if not len(values_ms):
        return dict.fromkeys(keys)
    v = np.asarray(values_ms, dtype=np.float64)
    fns: dict[str, Callable[[], Any]] = {
        "p50": lambda: np.percentile(v, 50.0),
        "p99": lambda: np.percentile(v, 99.0),
        "min": v.min,
        "max": v.max,
        "mean": v.mean,
        "std": v.std,
    }
    return {k: round(float(fns[k]()), 6) for k in keys}


def _ms(dt_s: float) -> float:
    return round(dt_s * 1e3, 6)  # the stamps are whole nanoseconds: no 100.99999999999999 ms


def pair_intervals(
    rows: Sequence[dict[str, Any]],
    a: Pattern,
    b: Pattern,
    mv: Sequence[str | None] | None = None,
) -> list[float]:
    """For each entry matching ``a``: ms to the first other entry matching ``b`` at or after it."""
    mv = moves(rows) if mv is None else mv
    bs = [i for i, r in enumerate(rows) if b.matches(r, mv[i])]
    tb = [rows[i]["t_s"] for i in bs]
    out = []
    for i, r in enumerate(rows):
        if not a.matches(r, mv[i]):
            continue
        j = bisect.bisect_left(tb, r["t_s"])
        while j < len(bs) and bs[j] == i:
            j += 1
        if j < len(bs) and tb[j] - r["t_s"] <= WINDOW_S:
            out.append(_ms(tb[j] - r["t_s"]))
    return out


def overlaps(rows: Sequence[dict[str, Any]], first: str = "apply") -> list[float]:
    """Ms between the two halves of each overlap of element pressure commands.

    An *apply* is an element's pressure command going from 0 to above 0, a *release* from
    above 0 to 0 (CAN commands and writes alike).  ``first = "apply"`` (the paper's τ): from
    each apply to a release of another element that was applied at that moment, when the
    release is the next change of any element's pressure command and comes in a later cycle
    (a gear change in one frame is no overlap).  ``first = "release"``: from each release to
    an apply of another element that is the next change.  Within :data:`WINDOW_S`.
    """
    level: dict[str, float] = {}
    events: list[tuple[float, str, str, frozenset[str]]] = []
    for r in rows:
        field = _NAME_FIELD.get(r["kind"]) if r["kind"] in ("write", "can_cmd") else None
        name, v = r.get(field or ""), r.get("value")
        if not (isinstance(name, str) and name.startswith(_PRESSURE)):
            continue
        if not isinstance(v, int | float):
            continue
        prev = level.get(name)
        if prev is not None and prev <= 0.0 < v:
            on = frozenset(k for k, x in level.items() if x > 0.0)
            events.append((r["t_s"], name, "apply", on))
        elif prev is not None and v <= 0.0 < prev:
            events.append((r["t_s"], name, "release", frozenset()))
        level[name] = float(v)
    second = "release" if first == "apply" else "apply"
    groups: dict[float, list[tuple[str, str, frozenset[str]]]] = {}
    for t, name, what, on in events:  # one group per cycle (entries of one cycle share t_s)
        groups.setdefault(t, []).append((name, what, on))
    times = sorted(groups)
    out = []
    for t, t_next in itertools.pairwise(times):
        here, nxt = groups[t], groups[t_next]
        if any(w == second for _, w, _ in here) or t_next - t > WINDOW_S:
            continue  # both halves in one cycle: a gear change, not an overlap
        for name, what, on in here:
            if what != first:
                continue
            if any(w == second and n != name and (first == "release" or n in on)
                   for n, w, _ in nxt):  # fmt: skip
                out.append(_ms(t_next - t))
    return out


def reactions(rows: Sequence[dict[str, Any]]) -> dict[str, list[float]]:
    """Per event name: ms from each event to the next command after it (beats do not count)."""
    out: dict[str, list[float]] = {}
    pending: list[tuple[str, float]] = []
    for r in rows:
        kind = r["kind"]
        if kind == "event":
            pending.append((str(r.get("name")), r["t_s"]))
            out.setdefault(str(r.get("name")), [])
        elif kind in COMMANDS and not (kind == "write" and r.get("tag") == "heartbeat"):
            for name, t in pending:
                out[name].append(_ms(r["t_s"] - t))
            pending = []
    return out


def faults(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Return the communication faults: name, start and end (None: not ended), by their start."""
    out: list[dict[str, Any]] = []
    running: list[tuple[Any, Any, dict[str, Any]]] = []  # name, endpoint, the reported fault
    for r in rows:
        name, ep = r.get("name"), r.get("endpoint")
        if r["kind"] == "fault_start":
            out.append({"name": name, "start": r["t_s"], "end": None})
            running.append((name, ep, out[-1]))
        elif r["kind"] == "fault_end":  # ends the last one started of that name (and endpoint)
            for i in range(len(running) - 1, -1, -1):
                n, e, f = running[i]
                if n == name and (ep is None or e is None or e == ep):
                    f["end"] = r["t_s"]
                    del running[i]
                    break
    return out


@dataclass
class Audit:
    """The report (:meth:`as_dict`) and the values behind its histograms."""

    report: dict[str, Any]
    series: dict[str, list[float]] = field(default_factory=dict)


PERIOD_KEYS = ("p50", "p99", "min", "max", "mean", "std")
PAIR_KEYS = ("p50", "p99", "min", "max")


def audit(
    rows: Sequence[dict[str, Any]],
    pairs: dict[str, tuple[Pattern, Pattern]],
    beat_timeout_s: float = 1.0,
) -> Audit:
    """Return the report of an event log's entries, with ``pairs`` besides the built-in one.

    :param beat_timeout_s: a gap between beats longer than this (the PLC's heartbeat timeout)
        is an absence of the automation, not a period: counted in ``heartbeat.absences``.
    """
    mv = moves(rows)
    beats = [r["t_s"] for r in rows if r["kind"] == "write" and r.get("tag") == "heartbeat"]
    gaps = [_ms(b - a) for a, b in itertools.pairwise(beats)]
    periods = [g for g in gaps if g <= beat_timeout_s * 1e3]
    p50 = stats_ms(periods, ("p50",))["p50"]
    jitter = [round(abs(p - p50), 6) for p in periods] if p50 is not None else []
    intervals = {
        "apply_to_release": overlaps(rows, "apply"),
        "release_to_apply": overlaps(rows, "release"),
    }
    for name, (a, b) in pairs.items():
        intervals[name] = pair_intervals(rows, a, b, mv)
    react = reactions(rows)
    report: dict[str, Any] = {
        "heartbeat": {
            "period_ms": stats_ms(periods, PERIOD_KEYS),
            "count": len(beats),
            "jitter_ms": stats_ms(jitter, ("p99",)),
            "absences": len(gaps) - len(periods),
        },
        "pairs": {
            n: {"interval_ms": stats_ms(v, PAIR_KEYS), "count": len(v)}
            for n, v in intervals.items()
        },
        "reactions": {
            n: {"ms": {**stats_ms(v, ("p50", "p99")), "count": len(v)}} for n, v in react.items()
        },
        "commands": {
            "writes": sum(r["kind"] == "write" for r in rows),
            "can_cmd": sum(r["kind"] == "can_cmd" for r in rows),
            "uds": sum(r["kind"] == "uds" for r in rows),
        },
        "faults": faults(rows),
    }
    series = {"heartbeat period": periods}
    series |= {f"pair {n}": v for n, v in intervals.items()}
    series |= {f"reaction {n}": v for n, v in react.items()}
    return Audit(report, series)
