"""The fixed cycle: a sans-I/O ``tick`` and an asyncio driver on a timerfd.

:class:`CycleRunner.tick` runs one cycle when the timer has fired: optional spin to the
deadline, wake latency, the work, execution time, period jitter, overrun/skip bookkeeping
(:class:`~bench_server.runtime.schedule.Schedule`) and the timing record.  It returns the
time to wake up next.  Tests drive it with a :class:`~bench_server.runtime.clock.ManualClock`.

:func:`drive` runs the ticks from the event loop: a timerfd armed at absolute
``CLOCK_MONOTONIC`` deadlines and registered with ``loop.add_reader`` -- the cycle runs in the
reader callback itself, no task switch.  Without timerfd it falls back to ``loop.call_later``
(millisecond-grained, reported at start-up).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.runtime.clock import Clock
    from bench_server.runtime.schedule import Schedule
    from bench_server.runtime.timerfd import TimerFd
    from bench_server.runtime.timing_log import TimingLog


@dataclass(frozen=True, slots=True)
class CycleRecord:
    """Timing of one executed cycle (ns)."""

    index: int
    deadline_ns: int
    latency_ns: int
    exec_ns: int
    jitter_ns: int
    overrun: bool
    skipped: int


class CycleRunner:
    """Runs ``work(k)`` at every deadline of ``schedule`` and logs the timing.

    :param schedule: deadline grid and overrun policy.
    :param work: the cycle's work; gets the cycle index.
    :param clock: monotonic clock (a manual one in tests).
    :param log: timing log receiving one record per executed cycle.
    :param spin_margin_ns: wake this early and busy-wait to the deadline.
    :param max_cycles: stop after this many executed cycles (``None``: no limit).
    """

    def __init__(
        self,
        schedule: Schedule,
        work: Callable[[int], None],
        clock: Clock,
        log: TimingLog,
        spin_margin_ns: int = 0,
        max_cycles: int | None = None,
    ) -> None:
        """Prepare; nothing runs until :meth:`tick`."""
        self.schedule = schedule
        self.work = work
        self.clock = clock
        self.log = log
        self.spin_margin_ns = spin_margin_ns
        self.max_cycles = max_cycles
        self.executed = 0
        self.last: CycleRecord | None = None
        self.stop_requested = False
        self._prev_wake: int | None = None
        self._prev_index = 0
        self._on_stop: Callable[[], None] | None = None

    def stop(self) -> None:
        """End after the cycle in progress (call from the event loop, between cycles)."""
        self.stop_requested = True
        if self._on_stop is not None:
            self._on_stop()

    @property
    def finished(self) -> bool:
        """True once stopped or the cycle budget is used up."""
        return self.stop_requested or (
            self.max_cycles is not None and self.executed >= self.max_cycles
        )

    def first_wake_ns(self) -> int:
        """Time to arm the timer for the first cycle."""
        return self.schedule.deadline(self.schedule.index) - self.spin_margin_ns

    def tick(self) -> int:
        """Run the due cycle; return the time to wake up for the next one.

        Exceptions from the work propagate after the cycle's record has been logged.
        """
        sched = self.schedule
        k = sched.index
        deadline = sched.deadline(k)
        clock = self.clock
        if self.spin_margin_ns:
            while clock.now_ns() < deadline:
                pass
        wake = clock.now_ns()
        if self._prev_wake is None:
            jitter = 0
        else:
            jitter = wake - self._prev_wake - (k - self._prev_index) * sched.period_ns
        self._prev_wake, self._prev_index = wake, k
        failure: BaseException | None = None
        try:
            self.work(k)
        except BaseException as err:  # logged below, then re-raised
            failure = err
        end = clock.now_ns()
        overrun, skipped = sched.finish(end)
        rec = CycleRecord(
            k, deadline - sched.t0_ns, wake - deadline, end - wake, jitter, overrun, skipped
        )
        self.last = rec
        self.log.append(*_fields(rec))
        self.executed += 1
        if failure is not None:
            raise failure
        return sched.deadline(sched.index) - self.spin_margin_ns


def _fields(r: CycleRecord) -> tuple[int, int, int, int, int, bool, int]:
    return (r.index, r.deadline_ns, r.latency_ns, r.exec_ns, r.jitter_ns, r.overrun, r.skipped)


async def drive(runner: CycleRunner, timer: TimerFd | None, clock: Clock) -> None:
    """Run ``runner`` on the event loop until it is finished or its work raises.

    :param timer: a timerfd, or ``None`` for the ``call_later`` fallback.
    """
    loop = asyncio.get_running_loop()
    done: asyncio.Future[None] = loop.create_future()
    handle: list[asyncio.TimerHandle] = []

    def fire() -> None:
        if done.done():
            return
        if timer is not None:
            timer.consume()
        try:
            nxt = runner.tick()
        except BaseException as err:
            done.set_exception(err)
            return
        if runner.finished:
            if not done.done():
                done.set_result(None)
        elif timer is not None:
            timer.arm_at(nxt)
        else:
            handle[:] = [loop.call_later(max(0.0, (nxt - clock.now_ns()) / 1e9), fire)]

    if timer is not None:
        loop.add_reader(timer.fd, fire)
        timer.arm_at(runner.first_wake_ns())
    else:
        handle[:] = [
            loop.call_later(max(0.0, (runner.first_wake_ns() - clock.now_ns()) / 1e9), fire)
        ]

    def request_stop() -> None:
        if not done.done():
            done.set_result(None)

    runner._on_stop = request_stop
    try:
        await done
    finally:
        runner._on_stop = None
        if timer is not None:
            loop.remove_reader(timer.fd)
        for h in handle:
            h.cancel()
