"""Sans-I/O models of a communication channel: delay with jitter, loss with bursts.

Each fault draws from its own seeded generator (:func:`rng`), so a run is the same run with
the same seed whatever other faults do.  Times are integer nanoseconds.

* :class:`Delay` -- a fixed delay plus jitter: ``uniform`` on ``[-j, +j]``, ``normal`` with
  standard deviation ``j``, or a measured ``histogram`` (bin edges and counts: a bin is drawn
  by its count, the value uniformly inside it).  A delay is never negative: draws below zero
  are zero.
* :class:`Loss` -- loss of a request or frame: independent (Bernoulli with ``p``) or in bursts
  by the Gilbert-Elliott model: a two-state Markov chain (good, bad) stepped once per
  message, ``p_gb`` the probability to go from good to bad, ``p_bg`` back, and a loss
  probability in each state.  The mean loss rate is
  ``(p_bg * loss_good + p_gb * loss_bad) / (p_gb + p_bg)``; the mean burst length in the
  bad state is ``1 / p_bg`` messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: the kinds of jitter a delay may have
JITTERS = ("none", "uniform", "normal", "histogram")


def rng(seed: int, index: int) -> np.random.Generator:
    """Return the generator of fault number ``index`` in a run seeded with ``seed``."""
    return np.random.default_rng([seed, index])


@dataclass(frozen=True)
class Delay:
    """A fixed delay plus jitter (milliseconds in, nanoseconds out).

    :param fixed_ms: the fixed part (>= 0).
    :param jitter: one of :data:`JITTERS`.
    :param jitter_ms: half-width (uniform) or standard deviation (normal).
    :param edges_ms: histogram bin edges (ascending, one more than ``counts``).
    :param counts: histogram counts per bin (>= 0, not all zero).
    """

    fixed_ms: float = 0.0
    jitter: str = "none"
    jitter_ms: float = 0.0
    edges_ms: tuple[float, ...] = ()
    counts: tuple[float, ...] = ()
    _cdf: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.jitter == "histogram":
            c = np.asarray(self.counts, dtype=float)
            object.__setattr__(self, "_cdf", np.cumsum(c) / c.sum())
        else:
            object.__setattr__(self, "_cdf", np.empty(0))

    @property
    def mean_ms(self) -> float:
        """The mean delay before clipping at zero."""
        if self.jitter != "histogram":
            return self.fixed_ms
        e, c = np.asarray(self.edges_ms), np.asarray(self.counts, dtype=float)
        return self.fixed_ms + float(((e[:-1] + e[1:]) / 2 * c).sum() / c.sum())

    def sample_ms(self, g: np.random.Generator) -> float:
        """Draw one delay in milliseconds (>= 0)."""
        d = self.fixed_ms
        if self.jitter == "uniform":
            d += g.uniform(-self.jitter_ms, self.jitter_ms)
        elif self.jitter == "normal":
            d += g.normal(0.0, self.jitter_ms)
        elif self.jitter == "histogram":
            i = min(int(np.searchsorted(self._cdf, g.random(), side="right")), len(self.counts) - 1)
            d += g.uniform(self.edges_ms[i], self.edges_ms[i + 1])
        return max(0.0, float(d))

    def sample_ns(self, g: np.random.Generator) -> int:
        """Draw one delay in nanoseconds (>= 0)."""
        return round(self.sample_ms(g) * 1e6)


@dataclass
class Loss:
    """Loss of messages: Bernoulli (``burst`` None) or Gilbert-Elliott bursts.

    :param p: the loss probability of the Bernoulli model.
    :param burst: ``(p_gb, p_bg, loss_good, loss_bad)`` of the Gilbert-Elliott model.
    """

    p: float = 0.0
    burst: tuple[float, float, float, float] | None = None
    bad: bool = False  # the Gilbert-Elliott state

    @property
    def rate(self) -> float:
        """The long-run loss rate."""
        if self.burst is None:
            return self.p
        p_gb, p_bg, lg, lb = self.burst
        return (p_bg * lg + p_gb * lb) / (p_gb + p_bg) if p_gb + p_bg > 0 else lg

    def lost(self, g: np.random.Generator) -> bool:
        """Step the model by one message; True if that message is lost."""
        if self.burst is None:
            return bool(g.random() < self.p)
        p_gb, p_bg, lg, lb = self.burst
        self.bad = bool(g.random() < (1.0 - p_bg if self.bad else p_gb))
        return bool(g.random() < (lb if self.bad else lg))
