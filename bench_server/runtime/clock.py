"""Clocks: CLOCK_MONOTONIC in integer nanoseconds, and a manual clock for tests."""

from __future__ import annotations

import time
from typing import Protocol

from bench_server.core.errors import BenchValueError


class Clock(Protocol):
    """Source of monotonic time in nanoseconds."""

    def now_ns(self) -> int:
        """Return the present time (ns)."""
        ...


class MonotonicClock:
    """``CLOCK_MONOTONIC``, the clock the timerfd expiries are on."""

    def now_ns(self) -> int:
        """Return ``time.monotonic_ns()``."""
        return time.monotonic_ns()


class ManualClock:
    """A clock that only moves when told to (tests, replay)."""

    def __init__(self, t_ns: int = 0) -> None:
        """Start at ``t_ns``."""
        self.t_ns = t_ns

    def now_ns(self) -> int:
        """Return the set time."""
        return self.t_ns

    def advance(self, dt_ns: int) -> None:
        """Move forward by ``dt_ns``."""
        if dt_ns < 0:
            raise BenchValueError("a manual clock does not run backwards")
        self.t_ns += dt_ns
