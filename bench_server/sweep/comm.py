"""Communication factors of a sweep: what the link between procedure and bench does to messages.

In process there is no bus, so the sweep puts one in between: every command the procedure
issues (a CAN command frame, a UDS request) and every answer it gets back (a UDS response, a
sample of the bench's values) travels through a :class:`Link` that delays, jitters and loses
it with the seeded models of :mod:`bench_server.faults.models`.  Times are integer
nanoseconds on the procedure's cycle grid, so a delay of 5 ms is exactly 5 cycles.

The factors (sweep parameters, all 0 by default = the perfect link of earlier sweeps):

* ``cmd_delay_ms`` / ``cmd_jitter_ms``: each command issued at t reaches the station at
  t + delay + U(-j, j), clipped at >= 0 and never before an earlier command of the same
  stream (one stream per CAN message id, one for UDS requests);
* ``answer_delay_ms`` / ``answer_jitter_ms``: the same for what the station answers (one
  stream for UDS responses, one for the samples the procedure reads);
* ``can_loss``: each CAN command frame lost with that probability (Bernoulli), or, with
  ``can_loss_burst`` = L >= 1, in bursts (Gilbert-Elliott: bad-state mean length L frames,
  every frame lost there, none in the good state, long-run rate ``can_loss``);
* ``uds_loss``: each UDS request and each UDS response lost with that probability;
* ``seed``: the seed of every generator (:func:`bench_server.faults.models.rng`); each
  stream's delay and loss draw from their own generator, so the jitter sequence of a seed
  does not change with the loss rate.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench_server.faults.models import Delay, Loss, rng

if TYPE_CHECKING:
    from collections.abc import Mapping

    import numpy as np

#: name -> (default, low, high)
FACTORS: dict[str, tuple[float, float, float]] = {
    "cmd_delay_ms": (0.0, 0.0, 10_000.0),
    "cmd_jitter_ms": (0.0, 0.0, 10_000.0),
    "answer_delay_ms": (0.0, 0.0, 10_000.0),
    "answer_jitter_ms": (0.0, 0.0, 10_000.0),
    "can_loss": (0.0, 0.0, 1.0),
    "can_loss_burst": (0.0, 0.0, 1e6),
    "uds_loss": (0.0, 0.0, 1.0),
    "seed": (0.0, 0.0, 2.0**32 - 1),
}
#: factors that must be whole numbers
INTEGER = frozenset({"seed"})
#: the factors that need CAN command frames (the timed procedure), and UDS (the routine)
CAN_ONLY = frozenset({"can_loss", "can_loss_burst"})
UDS_ONLY = frozenset({"uds_loss"})

#: generator indices of the streams (delay and loss draw from separate generators)
UDS_REQ, UDS_REQ_LOSS, UDS_RSP, UDS_RSP_LOSS, SAMPLES = 0, 1, 2, 3, 4
CAN_BASE = 10  # CAN message i: CAN_BASE + 2 i (delay), CAN_BASE + 2 i + 1 (loss)


def factors_of(variant: Mapping[str, float]) -> dict[str, float]:
    """Return the communication factors of a variant (all of them, defaults filled in)."""
    return {k: float(variant.get(k, d)) for k, (d, _, _) in FACTORS.items()}


def any_factor(variant: Mapping[str, float]) -> bool:
    """Tell whether a variant has any communication factor away from the perfect link."""
    return any(k in variant and k != "seed" and variant[k] != d for k, (d, _, _) in FACTORS.items())


def burst_problem(p: float, burst: float) -> str | None:
    """Why ``can_loss`` p with ``can_loss_burst`` L cannot be, or None.

    L = 0 is Bernoulli; otherwise L >= 1 frames, and the good-to-bad probability
    p / (1 - p) / L must be a probability (p <= L / (L + 1)).
    """
    if 0.0 < burst < 1.0:
        return f"can_loss_burst is a mean burst length in frames (>= 1, 0 = none), got {burst:g}"
    if burst == 0.0 or p in (0.0, 1.0):
        return None
    if p > burst / (burst + 1.0):
        return (
            f"can_loss {p:g} cannot have bursts of mean length {burst:g} "
            f"(at most {burst / (burst + 1.0):g})"
        )
    return None


def can_loss_model(p: float, burst: float) -> Loss:
    """Return the CAN frame loss model of ``can_loss`` and ``can_loss_burst`` (see the module)."""
    if burst == 0.0 or p in (0.0, 1.0):
        return Loss(p=p)
    p_bg = 1.0 / burst
    return Loss(burst=(p * p_bg / (1.0 - p), p_bg, 0.0, 1.0))


@dataclass
class Link:
    """One stream: delay with jitter, optional loss, FIFO (never reordered)."""

    delay: Delay
    g_delay: np.random.Generator
    loss: Loss | None = None
    g_loss: np.random.Generator | None = None
    queue: deque[tuple[int, Any]] = field(default_factory=deque)
    last_ns: int = 0
    sent: int = 0
    lost: int = 0

    @property
    def perfect(self) -> bool:
        """No delay, no jitter, no loss: what is sent arrives at once."""
        return (
            self.delay.fixed_ms == 0.0
            and self.delay.jitter_ms == 0.0
            and (self.loss is None or self.loss.rate == 0.0)
        )

    def send(self, now_ns: int, item: Any) -> int | None:
        """Send ``item`` at ``now_ns``; return its arrival time, or None if it is lost.

        The delay is drawn for every message, lost or not (the jitter sequence of a seed is
        the same whatever the loss).
        """
        self.sent += 1
        d = self.delay.sample_ns(self.g_delay)
        if self.loss is not None and self.g_loss is not None and self.loss.lost(self.g_loss):
            self.lost += 1
            return None
        at = max(self.last_ns, now_ns + d)
        self.last_ns = at
        self.queue.append((at, item))
        return at

    def due(self, now_ns: int) -> list[Any]:
        """Return what has arrived by ``now_ns``, in order."""
        out = []
        q = self.queue
        while q and q[0][0] <= now_ns:
            out.append(q.popleft()[1])
        return out


@dataclass
class Comm:
    """The links of one variant (see the module)."""

    factors: dict[str, float]
    can: dict[int, Link] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Build the UDS and sample links from the factors."""
        f = self.factors
        self.seed = int(f["seed"])
        cmd, ans = self._delay("cmd"), self._delay("answer")
        u = f["uds_loss"]
        self.uds_req = Link(cmd, rng(self.seed, UDS_REQ), Loss(p=u), rng(self.seed, UDS_REQ_LOSS))
        self.uds_rsp = Link(ans, rng(self.seed, UDS_RSP), Loss(p=u), rng(self.seed, UDS_RSP_LOSS))
        self.samples = Link(ans, rng(self.seed, SAMPLES))

    def _delay(self, side: str) -> Delay:
        d, j = self.factors[f"{side}_delay_ms"], self.factors[f"{side}_jitter_ms"]
        return Delay(d, "uniform" if j > 0 else "none", j)

    def can_link(self, index: int, can_id: int) -> Link:
        """Return the link of CAN command message number ``index`` (its id ``can_id``)."""
        link = self.can.get(can_id)
        if link is None:
            f = self.factors
            link = Link(
                self._delay("cmd"),
                rng(self.seed, CAN_BASE + 2 * index),
                can_loss_model(f["can_loss"], f["can_loss_burst"]),
                rng(self.seed, CAN_BASE + 2 * index + 1),
            )
            self.can[can_id] = link
        return link
