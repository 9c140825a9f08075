"""One-dimensional lookup table with linear interpolation and end-value hold.

Used for the valve characteristic (command -> target pressure) and for friction
coefficients over relative speed.  Outside the table the end values are held, as
Modelica's ``CombiTable1Ds`` does with ``extrapolation=HoldLastPoint``.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from itertools import pairwise

from bench_server.core.errors import BenchValueError


@dataclass(frozen=True, slots=True)
class LookupTable:
    """Piecewise-linear ``y(x)`` through the breakpoints ``(x[i], y[i])``.

    :param x: strictly increasing breakpoints (at least one).
    :param y: values at the breakpoints, same length as ``x``.
    :raises BenchValueError: if the lengths differ, the table is empty, or ``x`` is not strictly
        increasing.
    """

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        """Check the breakpoints once, so that evaluation needs no checks."""
        if len(self.x) != len(self.y):
            raise BenchValueError(f"x has {len(self.x)} entries but y has {len(self.y)}")
        if not self.x:
            raise BenchValueError("a lookup table needs at least one breakpoint")
        if any(b <= a for a, b in pairwise(self.x)):
            raise BenchValueError("x must be strictly increasing")

    @classmethod
    def constant(cls, value: float) -> LookupTable:
        """Return a table that is ``value`` everywhere."""
        return cls((0.0,), (value,))

    def __call__(self, x: float) -> float:
        """Interpolate linearly at ``x``; hold the end values outside the breakpoints."""
        xs = self.x
        if x <= xs[0]:
            return self.y[0]
        if x >= xs[-1]:
            return self.y[-1]
        i = bisect_right(xs, x)
        x0, x1 = xs[i - 1], xs[i]
        y0, y1 = self.y[i - 1], self.y[i]
        return y0 + (y1 - y0) * (x - x0) / (x1 - x0)

    @property
    def y_min(self) -> float:
        """Smallest value the table can return."""
        return min(self.y)

    @property
    def y_max(self) -> float:
        """Largest value the table can return."""
        return max(self.y)
