"""Linear interpolation in a padded lookup table (the compiled twin of ``LookupTable``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
TX, TY = 0, 1  # rows of a stacked table: breakpoints, values


@njit(cache=True, inline="always")
def interp(t: NDArray[F64], k: int, x: float) -> float:
    """Return ``y(x)`` of table ``k`` of ``t`` (:func:`tables`), end values held outside.

    ``y = y0 + (y1 - y0) (x - x0) / (x1 - x0)`` on the segment ``x0 <= x < x1`` of the
    breakpoints ``t[k, TX]`` and values ``t[k, TY]``, the same arithmetic as
    :meth:`bench_server.plant.lookup.LookupTable.__call__`.  A table padded with copies of
    its last point gives the same values as the unpadded one.
    """
    n = t.shape[2]
    if x <= t[k, TX, 0]:
        return float(t[k, TY, 0])
    if x >= t[k, TX, n - 1]:
        return float(t[k, TY, n - 1])
    i = 1
    while t[k, TX, i] <= x:
        i += 1
    x0, x1 = t[k, TX, i - 1], t[k, TX, i]
    y0, y1 = t[k, TY, i - 1], t[k, TY, i]
    return float(y0 + (y1 - y0) * (x - x0) / (x1 - x0))


def pad(
    tables: list[tuple[tuple[float, ...], tuple[float, ...]]],
) -> tuple[NDArray[F64], NDArray[F64], NDArray[np.int64]]:
    """Stack tables of different lengths into ``(xs, ys, ns)``, padded with the last point.

    ``ns`` are the original lengths; :func:`tables` stacks ``xs`` and ``ys`` for the kernel.
    """
    n = max(len(x) for x, _ in tables)
    xs = np.zeros((len(tables), n))
    ys = np.zeros((len(tables), n))
    ns = np.zeros(len(tables), dtype=np.int64)
    for k, (x, yv) in enumerate(tables):
        xs[k, : len(x)] = x
        ys[k, : len(yv)] = yv
        xs[k, len(x) :] = x[-1]
        ys[k, len(yv) :] = yv[-1]
        ns[k] = len(x)
    return xs, ys, ns


def tables(tabs: list[tuple[tuple[float, ...], tuple[float, ...]]]) -> NDArray[F64]:
    """Return ``t[k, TX]`` breakpoints and ``t[k, TY]`` values of every table, padded."""
    xs, ys, _ = pad(tabs)
    return np.ascontiguousarray(np.stack([xs, ys], axis=1))
