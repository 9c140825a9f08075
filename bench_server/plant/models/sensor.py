"""Pulse-wheel speed sensor: edges of a toothed wheel -> speed every sample period.

One call per plant cycle ``[t0, t0 + h]`` with the shaft speed at its start ``w0`` and end
``w1`` (rad/s).  The wheel has ``z`` teeth; both edges of each tooth count, so there are
``2 z`` edges per revolution.  In edge units ``e = phi 2z / 2 pi`` the wheel turns by the
trapezoid

    e1 = e0 + h (w0 + w1) / 2 * 2z / (2 pi)

and an edge lies at every integer ``m`` crossed.  Its time is interpolated linearly within
the cycle and quantised to 1 us (the counter's clock and glitch filter):

    t_m = round(t0 + h (m - e0) / (e1 - e0))          [us]

Every sample period ``T`` (at the first cycle end at or after the sample time) the counter
turns its edges into a speed.  ``k`` edge intervals ended by the last edge ``t_last``; they
start at the last edge of the previous window ``t_ref`` (``k`` = edges in this window), or,
after a pause longer than ``2 T``, at this window's first edge (``k`` = edges - 1):

    n = 2 pi k / (2 z_cfg (t_last - t_ref))           [rad/s]

A window without an edge repeats the previous sample, and reads 0 once no edge came for more
than ``2 T`` (so the slowest speed seen is one edge per ``2 T``: ``w_min = pi / (2 z T)``).
The output is the mean of the last ``N`` samples, signed by the direction of the last edge if
the sensor is direction-capable (else its magnitude).

Defects as parameters: ``z_real != z_cfg`` (the wheel has another tooth count than the
counter assumes: the reading scales by ``z_real / z_cfg``), missing teeth (the edges of
``missing`` consecutive teeth are absent once per revolution) and dropout (no edges at all).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from numpy.typing import NDArray

F64 = np.float64
TWO_PI = 2.0 * math.pi

# entries of the sensor parameter array
P_Z_REAL, P_Z_CFG, P_T_US, P_NAVG, P_DIR, P_MISSING, P_DROPOUT = range(7)
SENSOR_PARAMS = 7
# columns of the sensor state: edge coordinate in [0, 2 z_real), last edge of the previous
# window, first and last edge of this one (us, -1: none), edges in this window, next sample
# time (us), direction of the last edge (+-1), ring index, output; then the N-sample ring
S_E, S_T_REF, S_T_FIRST, S_T_LAST, S_N, S_NEXT, S_DIR, S_K, S_OUT = range(9)
S_RING = 9


def state_size(p: NDArray[F64]) -> int:
    """Length of the state array of a sensor with parameters ``p``."""
    return S_RING + int(p[P_NAVG])


@njit(cache=True)
def _valid_after(x: float, period: float, gap: float) -> float:
    """Return the smallest edge index ``m > x`` that is not one of a missing tooth's edges."""
    m = math.floor(x) + 1.0
    r = m - period * math.floor(m / period)
    return m + (gap - r) if r < gap else m


@njit(cache=True)
def _valid_upto(x: float, period: float, gap: float) -> float:
    """Return the largest edge index ``m <= x`` that is not one of a missing tooth's edges."""
    m = math.floor(x)
    r = m - period * math.floor(m / period)
    return m - r - 1.0 if r < gap else m


@njit(cache=True)
def _count(x: float, period: float, gap: float) -> float:
    """Present edges ``m <= x`` counted from an arbitrary origin (differences are exact)."""
    m = math.floor(x)
    q = math.floor(m / period)
    r = m - q * period
    return m + 1.0 - q * gap - min(r + 1.0, gap)


@njit(cache=True)
def speed_sensor(p: NDArray[F64], s: NDArray[F64], w0: float, w1: float, t0_s: float,
                 h_s: float) -> float:  # fmt: skip
    """One plant cycle of the sensor; return its output speed (rad/s), see the module."""
    period = 2.0 * p[P_Z_REAL]
    gap = 2.0 * p[P_MISSING]
    t0 = t0_s * 1e6
    h = h_s * 1e6
    t_end = math.floor(t0 + h + 0.5)
    e0 = s[S_E]
    e1 = e0 + h_s * 0.5 * (w0 + w1) * period / TWO_PI
    if p[P_DROPOUT] == 0.0 and e1 != e0:
        lo, hi = (e0, e1) if e1 > e0 else (e1, e0)
        n = _count(hi, period, gap) - _count(lo, period, gap)
        if n > 0.0:
            a = _valid_after(lo, period, gap)
            b = _valid_upto(hi, period, gap)
            first, last = (a, b) if e1 > e0 else (b, a)
            t_first = math.floor(t0 + h * (first - e0) / (e1 - e0) + 0.5)
            t_last = math.floor(t0 + h * (last - e0) / (e1 - e0) + 0.5)
            if s[S_N] == 0.0:
                s[S_T_FIRST] = t_first
            s[S_T_LAST] = t_last
            s[S_N] += n
            s[S_DIR] = 1.0 if e1 > e0 else -1.0
    s[S_E] = e1 - period * math.floor(e1 / period)
    if t_end + 0.5 < s[S_NEXT]:
        return float(s[S_OUT])
    navg = int(p[P_NAVG])
    timeout = 2.0 * p[P_T_US]
    prev = s[S_RING + (int(s[S_K]) + navg - 1) % navg]
    if s[S_N] > 0.0:
        if s[S_T_REF] >= 0.0 and s[S_T_FIRST] - s[S_T_REF] <= timeout:
            k, dt = s[S_N], s[S_T_LAST] - s[S_T_REF]
        else:
            k, dt = s[S_N] - 1.0, s[S_T_LAST] - s[S_T_FIRST]
        n_new = TWO_PI * k / (2.0 * p[P_Z_CFG] * dt * 1e-6) if k > 0.0 and dt > 0.0 else prev
        s[S_T_REF] = s[S_T_LAST]
        s[S_N] = 0.0
    elif s[S_T_LAST] < 0.0 or t_end - s[S_T_LAST] > timeout:
        n_new = 0.0
    else:
        n_new = prev
    kk = int(s[S_K])
    s[S_RING + kk] = n_new
    s[S_K] = (kk + 1) % navg
    total = 0.0
    for i in range(navg):
        total += s[S_RING + i]
    mean = total / navg
    s[S_OUT] = s[S_DIR] * mean if p[P_DIR] != 0.0 else mean
    s[S_NEXT] += p[P_T_US]
    return float(s[S_OUT])


@njit(cache=True)
def speed_sensor_trace(p: NDArray[F64], s: NDArray[F64], w: NDArray[F64], t0_s: float,
                       h_s: float) -> NDArray[F64]:  # fmt: skip
    """Run :func:`speed_sensor` over a speed trace ``w`` (one value per cycle end).

    ``w[0]`` is the speed at ``t0_s``; the result has the sensor's output after each of the
    ``len(w) - 1`` cycles.
    """
    out = np.empty(w.shape[0] - 1)
    for k in range(w.shape[0] - 1):
        out[k] = speed_sensor(p, s, w[k], w[k + 1], t0_s + k * h_s, h_s)
    return out


@njit(cache=True)
def speed_sensor_bank(p: NDArray[F64], s: NDArray[F64], w0: NDArray[F64], w1: NDArray[F64],
                      t0_s: float, h_s: float, out: NDArray[F64]) -> None:  # fmt: skip
    """One plant cycle of several sensors at once: row ``i`` of ``p`` and ``s`` is sensor ``i``.

    ``out[i]`` takes sensor ``i``'s output (one call per cycle for a bench's sensors).
    """
    for i in range(p.shape[0]):
        out[i] = speed_sensor(p[i], s[i], w0[i], w1[i], t0_s, h_s)


def initial_state(p: NDArray[F64], w: float, t_s: float) -> NDArray[F64]:
    """Return a sensor's state at ``t_s``, turning steadily at ``w`` (no edge seen yet)."""
    s = np.zeros(state_size(p))
    s[S_T_REF] = s[S_T_FIRST] = s[S_T_LAST] = -1.0
    s[S_NEXT] = math.floor(t_s * 1e6 + 0.5) + p[P_T_US]
    s[S_DIR] = -1.0 if w < 0.0 else 1.0
    reading = 0.0 if p[P_DROPOUT] != 0.0 else abs(w) * p[P_Z_REAL] / p[P_Z_CFG]
    s[S_RING:] = reading
    s[S_OUT] = s[S_DIR] * reading if p[P_DIR] != 0.0 else reading
    return s
