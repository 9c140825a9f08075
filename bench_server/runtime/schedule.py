"""Fixed-cycle deadlines with a bounded catch-up (sans-I/O).

Cycle ``k`` is due at the absolute deadline ``d_k = t0 + phase + k T`` (no drift: deadlines
never depend on when work ran).  After cycle ``k`` ends at ``t_end``:

* ``t_end <= d_{k+1}``: the next cycle is ``k + 1``, on time;
* the work overran into later deadlines: while at most ``max_catch_up`` further deadlines
  have passed, the late cycles run back to back (catch-up);
* more than that: the passed cycles are *skipped* -- the next cycle is the first whose
  deadline is still ahead -- and counted.

A cycle's *overrun* flag says its work was not done by the next deadline.
"""

from __future__ import annotations

from dataclasses import dataclass

from bench_server.core.errors import BenchValueError


@dataclass(slots=True)
class Schedule:
    """Deadline arithmetic of one run.

    :param period_ns: cycle period T.
    :param t0_ns: start of the grid (monotonic ns).
    :param phase_ns: offset of the grid within the period (e.g. T/2 to stay off kernel ticks).
    :param max_catch_up: passed deadlines run late before skipping starts.
    """

    period_ns: int
    t0_ns: int
    phase_ns: int = 0
    max_catch_up: int = 3
    index: int = 0
    skipped_total: int = 0
    overruns_total: int = 0

    def __post_init__(self) -> None:
        """Check the arguments."""
        if self.period_ns <= 0:
            raise BenchValueError(f"period_ns must be positive, got {self.period_ns}")
        if not 0 <= self.phase_ns < self.period_ns:
            raise BenchValueError(f"phase_ns must lie in [0, period), got {self.phase_ns}")
        if self.max_catch_up < 0:
            raise BenchValueError(f"max_catch_up must not be negative, got {self.max_catch_up}")

    def deadline(self, k: int) -> int:
        """Absolute deadline of cycle ``k``."""
        return self.t0_ns + self.phase_ns + k * self.period_ns

    def finish(self, end_ns: int) -> tuple[bool, int]:
        """Close the current cycle that ended at ``end_ns``; move to the next one.

        :return: ``(overrun, skipped)`` -- whether this cycle overran, and how many cycles are
            skipped before the next one runs.
        """
        nxt = self.index + 1
        overrun = end_ns > self.deadline(nxt)
        skipped = 0
        if overrun:
            self.overruns_total += 1
            # cycles nxt, nxt+1, ... whose deadlines lie strictly before end_ns are late
            late = (end_ns - self.deadline(nxt) - 1) // self.period_ns + 1
            if late > self.max_catch_up:
                skipped = late  # resume at the first deadline still ahead
        self.index = nxt + skipped
        self.skipped_total += skipped
        return overrun, skipped
