"""Second-order lag (PT2) integrated with explicit Euler.

``y'' = w0^2 (u - y) - 2 zeta w0 y'``, state ``(y, y')``.  Explicit Euler stays stable and free
of numerical sign flipping while ``h |p| < 1`` for both poles ``p``; the configuration checks
this against the solver step before a model is built.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench_server.plant.params import Pt2Params


class Pt2:
    """One PT2 element with unit static gain."""

    __slots__ = ("_d", "_w2", "dy", "y")

    def __init__(self, params: Pt2Params, y0: float = 0.0) -> None:
        """Create the element at rest at output ``y0``."""
        self._w2 = params.omega_rad_s * params.omega_rad_s
        self._d = 2.0 * params.damping * params.omega_rad_s
        self.y = y0
        self.dy = 0.0

    def reset(self, y0: float) -> None:
        """Put the element at rest at output ``y0``."""
        self.y = y0
        self.dy = 0.0

    def step(self, u: float, dt_s: float) -> float:
        """Advance one explicit-Euler step with input ``u``; return the new output."""
        ddy = self._w2 * (u - self.y) - self._d * self.dy
        self.y += dt_s * self.dy
        self.dy += dt_s * ddy
        return self.y
