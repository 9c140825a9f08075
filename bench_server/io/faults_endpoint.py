"""The ``faults`` endpoint kind: the fault layer's schedule, stepped by the cycle.

It is opened first, so that the transports opened after it find the layer
(``ctx.opened["faults"].layer``) and put their impairments in front of themselves: the TCP
endpoints a proxy with release queues (:mod:`bench_server.io.impair_tcp`), the CAN node a
:class:`~bench_server.faults.can.CanImpairer`.  Per cycle, before any other endpoint drains,
it starts and ends faults on the station's simulated time and signals, writes each start and
end into the station's audit trail (the event log and the recording take it from there), and
releases the TCP messages that are due.  Faults come from the schedule file (``--faults``)
and from the control socket (``comm_fault``, ``comm_clear``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from bench_server.config.faults import endpoints_on, load_schedule
from bench_server.core.errors import BenchValueError
from bench_server.faults.layer import FaultLayer
from bench_server.io.endpoint import Endpoint

if TYPE_CHECKING:
    from bench_server.config.faults import FaultConfig
    from bench_server.faults.layer import Impairment
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station


def signal_of(station: Station) -> Any:
    """Return the trigger signals' reader of ``station``."""

    def signal(name: str) -> Any:
        out = station.last
        if name == "t_s":
            return station.t_s
        if name == "gear":
            return station.tcu.gear
        if name == "plc_mode":
            return station.plc.mode.name
        if name == "plc_fault":
            return station.plc.fault.name
        if name == "uds_session":
            return int(station.uds.session)
        if name == "oil_temperature_c":
            return station.plc.oil_c
        if name == "tcu_timed_out":
            return float(station.tcu.timed_out)
        if name == "park_state":
            return out.park_state if out is not None else "out"
        return float(getattr(out, name)) if out is not None else 0.0

    return signal


class FaultsKind(Endpoint):
    """The fault layer of one run."""

    name = "faults"
    status_path = ("faults",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Load and check the schedule.

        :raises ConfigError: naming the schedule file, the fault's field and the reason.
        """
        self._ctx = ctx
        gears = ctx.station.params.train.gears
        faults, seed = load_schedule(ctx.cfg, gears, ctx.config_path)
        self.layer = FaultLayer(faults, seed)
        self.proxies: dict[str, Any] = {}  # endpoint -> ImpairedListener
        self.hooks: list[Any] = []  # other transports' fault_started/fault_ended owners
        self._signal = signal_of(ctx.station)
        self._half_ns = round(ctx.station.params.cycle_s * 1e9) // 2
        self._pending: list[Any] = []
        #: what is due by this is released in the cycle in progress (monotonic ns)
        self.until_ns = 0
        self._tasks: set[Any] = set()
        self._start_ns = 0  # when this cycle's drain ran (monotonic)
        self._work_ns = 0  # how long the last cycle took from drain to emit

    def add(self, spec: FaultConfig, station: Station) -> Impairment:
        """Inject one fault live (from the control socket); it starts in this cycle or later.

        :raises BenchValueError: its endpoint is off.
        """
        on = endpoints_on(self._ctx.cfg)
        if not on[spec.endpoint]:
            raise BenchValueError(f"{spec.endpoint} is switched off in this run")
        imp = self.layer.add(spec, station.t_s)
        self._step(station)
        return imp

    def clear(self, name: str, station: Station) -> list[str]:
        """End a fault (``*``: all, if any) now.

        :raises BenchValueError: no fault of that name is pending or active.
        """
        hit = self.layer.clear(name)
        if not hit and name != "*":
            names = [f.name for f in self.layer.faults if f.state != "ended"]
            raise BenchValueError(
                f"no pending or active fault {name!r}; there are: {', '.join(names) or 'none'}"
            )
        self._step(station)
        return [f.name for f in hit]

    def _step(self, station: Station) -> None:
        for what, imp in self.layer.update(station.t_s, self._signal):
            station.audit.append((station.t_s, what, imp.describe()))
            for owner in [*self.proxies.values(), *self.hooks]:
                hook = owner.fault_started if what == "fault_start" else owner.fault_ended
                self._pending.append(hook(imp))

    def drain(self, station: Station) -> None:
        """Start and end faults; release the TCP messages due."""
        if self.layer.pending:
            self._step(station)
        if self._pending:
            import asyncio

            loop = asyncio.get_running_loop()
            for coro in self._pending:
                task = loop.create_task(coro)
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
            self._pending.clear()
        self.until_ns = self._until()
        self._start_ns = now = time.monotonic_ns()
        if self.proxies:
            # TCP: a client sees the time of writing. Messages are released at the start and
            # at the end of each cycle, each at the release point nearest to its due time:
            # here up to half-way to this cycle's end (its length estimated by the last one's)
            for p in self.proxies.values():
                p.release(now + self._work_ns // 2)

    def emit(self, station: Station, k: int) -> None:
        """Release the TCP messages due by half-way to the next cycle's start.

        Answers to requests that came in while the cycle ran are made just after it: without
        this second release point their delay would be rounded up by most of a period.
        Faults start and end here too, on the cycle's own time: the next cycle's frames meet
        the same faults however late the drain runs (split mode, a loaded machine).
        """
        if self.layer.pending:
            self._step(station)
        now = time.monotonic_ns()
        self._work_ns = now - self._start_ns
        if self.proxies:
            next_start = now - self._work_ns + 2 * self._half_ns
            for p in self.proxies.values():
                p.release(now + max(0, next_start - now) // 2)

    def _until(self) -> int:
        """Release CAN frames due by this cycle's deadline plus half a period (monotonic ns).

        The deadline, not the time of waking: frames go on the cycle grid, so a delayed frame
        goes a whole number of cycles later, whatever the wake latency of either cycle.
        """
        now = time.monotonic_ns()
        due = self._ctx.due()  # the next deadline, wall clock
        if due is None:
            return now + self._half_ns
        deadline = now + round((due - time.time()) * 1e9) - 2 * self._half_ns
        return min(deadline, now) + self._half_ns

    def status(self) -> dict[str, Any]:
        """Seed, faults, and what each proxy did."""
        return {
            **self.layer.status(),
            "proxies": {k: p.status() for k, p in self.proxies.items()},
        }

    def describe(self) -> str:
        """Say the layer is on, how many faults are scheduled, with which seed."""
        n = len(self.layer.faults)
        src = self._ctx.cfg.faults.file
        return f"on, {n} scheduled{f' from {src}' if src else ''}, seed {self.layer.seed}"

    async def close(self) -> None:
        """Forget the transitions not yet acted on (the transports are closed)."""
        for coro in self._pending:
            coro.close()
        self._pending.clear()


def make(ctx: EndpointContext) -> FaultsKind:
    """Registry factory of the ``faults`` kind."""
    return FaultsKind(ctx)
