"""Bounded statistics of the timing log: fixed-bin histograms instead of kept records.

:class:`StreamStats` takes the records a buffer at a time (in the log's writer thread, never
in the cycle) and gives the same dictionary as :func:`~bench_server.runtime.timing_log.summary`
of all those records, in constant memory.

Resolution: latency, |jitter| and execution time go into 1 µs bins from -1 ms to 20 ms
(21 000 bins), with the exact minimum and maximum beside them.  A percentile is interpolated
between the centres of the bins of its two order statistics (as ``numpy.percentile`` does
between the values), so it is within 0.5 µs of the exact one.  Values outside the range are
counted, not binned: a percentile that falls among them reads as the exact minimum or maximum
(at a 1 ms period, 20 ms is twenty periods late).  Counts, ``max_us`` and ``duration_s`` are
exact.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

BIN_NS = 1_000
LOW_NS = -1_000_000
HIGH_NS = 20_000_000
NBINS = (HIGH_NS - LOW_NS) // BIN_NS
QUANTILES = (("p50_us", 0.5), ("p90_us", 0.9), ("p99_us", 0.99), ("p999_us", 0.999))


class Histogram:
    """Counts of nanosecond values in fixed bins, with under/overflow and the exact extremes."""

    __slots__ = ("counts", "max_ns", "min_ns", "n", "over", "under")

    def __init__(self) -> None:
        """Start empty."""
        self.counts = np.zeros(NBINS, dtype=np.int64)
        self.n = 0
        self.under = 0
        self.over = 0
        self.min_ns = 0
        self.max_ns = 0

    def add(self, values_ns: NDArray[Any]) -> None:
        """Count ``values_ns`` (integers, ns)."""
        if values_ns.size == 0:
            return
        v = values_ns.astype(np.int64, copy=False)
        lo, hi = int(v.min()), int(v.max())
        self.min_ns = lo if self.n == 0 else min(self.min_ns, lo)
        self.max_ns = hi if self.n == 0 else max(self.max_ns, hi)
        self.n += int(v.size)
        b = (v - LOW_NS) // BIN_NS
        below, above = b < 0, b >= NBINS
        self.under += int(np.count_nonzero(below))
        self.over += int(np.count_nonzero(above))
        inside = b[~(below | above)]
        if inside.size:
            self.counts += np.bincount(inside, minlength=NBINS)

    def _order_stat_ns(self, cum: NDArray[Any], j: int) -> float:
        """Estimate the ``j``-th smallest value (0-based): its bin's centre, within the extremes."""
        if j < self.under:
            return float(self.min_ns)
        b = int(np.searchsorted(cum, j - self.under, side="right"))
        if b >= NBINS:
            return float(self.max_ns)
        centre = LOW_NS + (b + 0.5) * BIN_NS
        return min(max(centre, float(self.min_ns)), float(self.max_ns))

    def percentiles_us(self) -> dict[str, float | None]:
        """Return p50/p90/p99/p99.9/max in microseconds, as ``percentiles_us`` of the values."""
        if self.n == 0:
            return {"p50_us": None, "p90_us": None, "p99_us": None, "p999_us": None, "max_us": None}
        cum = np.cumsum(self.counts)
        out: dict[str, float | None] = {}
        for key, q in QUANTILES:
            h = (self.n - 1) * q
            j = int(np.floor(h))
            a = self._order_stat_ns(cum, j)
            b = self._order_stat_ns(cum, min(j + 1, self.n - 1))
            out[key] = (a + (h - j) * (b - a)) / 1e3
        out["max_us"] = self.max_ns / 1e3
        return out


class StreamStats:
    """Running summary of timing records: histograms of latency, |jitter|, exec; counts.

    :param period_ns: cycle period (a record is late when its latency exceeds it).
    """

    def __init__(self, period_ns: int) -> None:
        """Start with no records."""
        self.period_ns = period_ns
        self.cycles = 0
        self.first_deadline_ns = 0
        self.last_deadline_ns = 0
        self.first_index: int | None = None
        self.last_index: int | None = None
        self.latency = Histogram()
        self.jitter = Histogram()
        self.exec = Histogram()
        self.overruns = 0
        self.skipped = 0
        self.late = 0

    def add(self, recs: NDArray[Any]) -> None:
        """Take the next records (in order); the very first one's jitter is left out."""
        if recs.size == 0:
            return
        lat = recs["latency_ns"]
        self.latency.add(lat)
        jit = recs["jitter_ns"] if self.cycles else recs["jitter_ns"][1:]
        self.jitter.add(np.abs(jit))
        self.exec.add(recs["exec_ns"])
        self.overruns += int(np.count_nonzero(recs["overrun"]))
        self.skipped += int(recs["skipped"].sum())
        self.late += int(np.count_nonzero(lat > self.period_ns))
        if self.first_index is None:
            self.first_index = int(recs["index"][0])
            self.first_deadline_ns = int(recs["deadline_ns"][0])
        self.last_index = int(recs["index"][-1])
        self.last_deadline_ns = int(recs["deadline_ns"][-1])
        self.cycles += int(recs.size)

    def copy(self) -> StreamStats:
        """Return an independent copy (to add records to without changing this one)."""
        return copy.deepcopy(self)

    def summary(self) -> dict[str, Any]:
        """Return the keys of ``summary(header, recs)``, percentiles from the histograms."""
        return {
            "cycles": self.cycles,
            "period_us": self.period_ns / 1e3,
            "duration_s": self.last_deadline_ns / 1e9 if self.cycles else 0.0,
            "latency": self.latency.percentiles_us(),
            "jitter": self.jitter.percentiles_us(),
            "exec": self.exec.percentiles_us(),
            "overruns": self.overruns,
            "skipped": self.skipped,
            "late_over_1_period": self.late,
        }
