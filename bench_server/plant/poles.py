"""Pole analysis of the kpki loop (paper eqs. 8 and 9) and explicit-Euler checks.

With the limiter inactive, mass ``m`` and the PI controller ``K_PI (1 + 1/(Ti s))`` form the
loop of paper Fig. 11.  Its denominator is ``s^2 + K_m K_PI s + K_m K_PI / Ti`` with
``K_m = 1/m`` (the printed eq. 8 is the transfer function to the friction force; the one to
the relative speed has the same denominator).  The poles (eq. 9)

    p = -K_m K_PI / 2 +- sqrt((K_m K_PI / 2)^2 - K_m K_PI / Ti)

are real, so the friction force does not oscillate, when ``K_PI >= 4 m / Ti``.  Explicit
Euler with step ``h`` is stable for a real pole while ``h |p| < 2`` and free of sign
flipping (the discrete mode ``1 + h p`` stays positive) while ``h |p| < 1``.
For a rotational contact read ``m`` as the effective inertia the element sees.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass

from bench_server.core.errors import BenchValueError


def kpki_poles(mass: float, k_pi: float, ti_s: float) -> tuple[complex, complex]:
    """Return the two closed-loop poles (1/s) of eq. 9, the slower one first.

    :raises BenchValueError: if any argument is not positive.
    """
    if mass <= 0.0 or k_pi <= 0.0 or ti_s <= 0.0:
        raise BenchValueError(f"mass, k_pi and ti_s must be positive, got {mass}, {k_pi}, {ti_s}")
    a = k_pi / mass / 2.0
    root = cmath.sqrt(a * a - k_pi / mass / ti_s)
    return (-a + root, -a - root)


def k_pi_min(mass: float, ti_s: float) -> float:
    """Return the smallest K_PI with real poles, ``4 m / Ti``.

    :raises BenchValueError: if an argument is not positive.
    """
    if mass <= 0.0 or ti_s <= 0.0:
        raise BenchValueError(f"mass and ti_s must be positive, got {mass}, {ti_s}")
    return 4.0 * mass / ti_s


@dataclass(frozen=True, slots=True)
class EulerCheck:
    """Result of :func:`euler_check` for a set of poles and a step size.

    :param h_abs_p: ``h |p|`` per pole.
    :param stable: every discrete mode ``1 + h p`` has magnitude below 1 (for real poles:
        ``h |p| < 2``).
    :param no_sign_flip: every pole is real with ``h |p| < 1``.
    """

    h_abs_p: tuple[float, ...]
    stable: bool
    no_sign_flip: bool


def euler_check(poles: tuple[complex, ...], h_s: float) -> EulerCheck:
    """Check the explicit-Euler stability domain for ``poles`` at step ``h_s``.

    :raises BenchValueError: if ``h_s`` is not positive.
    """
    if h_s <= 0.0:
        raise BenchValueError(f"h_s must be positive, got {h_s}")
    habs = tuple(h_s * abs(p) for p in poles)
    stable = all(abs(1.0 + h_s * p) < 1.0 for p in poles)
    no_flip = all(abs(p.imag) == 0.0 and h_s * abs(p) < 1.0 for p in poles) and stable
    return EulerCheck(habs, stable, no_flip)
