"""The control requests' one way into the cycle, shared by the control socket and the HMI.

A request is queued here and applied by the cycle (the single writer): in the single mode by
:meth:`Inbox.drain` at the next cycle, in the split mode by the cycle process, which the
request is sent to at once.  Communication faults are the fault layer's, which runs beside
the endpoints: they are applied here, not by the station.
"""

from __future__ import annotations

import asyncio
import collections
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import BenchValueError
from bench_server.station.requests import CommClear, CommFault, Request, Status, Stop

if TYPE_CHECKING:
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station


class Inbox:
    """Requests waiting for the cycle, each answered with the whole ``status`` reply."""

    def __init__(self, ctx: EndpointContext) -> None:
        """Nothing queued yet."""
        self._ctx = ctx
        self._queue: collections.deque[tuple[Request, asyncio.Future[dict[str, Any]]]] = (
            collections.deque()
        )

    async def handle(self, req: Request) -> dict[str, Any]:
        """Queue a request for the cycle and wait for its result.

        ``status`` and ``stop`` are answered at once (whoever asked for ``stop`` stops the
        server after replying).

        :raises ValueError: the request was refused; nothing was changed.
        """
        remote = self._ctx.remote
        if remote is not None:  # the split mode: the cycle applies it in its process
            if isinstance(req, CommFault | CommClear):  # the fault layer is here
                self._comm(req, self._ctx.station)
            applied = None if isinstance(req, Status | Stop | CommFault | CommClear) else req
            return await remote.full_status(applied)  # type: ignore[no-any-return]
        if isinstance(req, Status | Stop):
            return self._ctx.full_status()
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._queue.append((req, fut))
        return await fut

    def drain(self, station: Station) -> None:
        """Apply the queued requests in order; answer each (a refusal is its error)."""
        while self._queue:
            req, fut = self._queue.popleft()
            if fut.done():  # the requester gave up
                continue
            try:
                if isinstance(req, CommFault | CommClear):
                    self._comm(req, station)
                else:
                    station.apply(req)
            except ValueError as err:
                fut.set_exception(err)
            else:
                fut.set_result(self._ctx.full_status())

    def _comm(self, req: CommFault | CommClear, station: Station) -> None:
        """Hand a communication-fault request to the fault layer.

        :raises BenchValueError: the layer is off, the fault's endpoint is off, no such fault.
        """
        faults: Any = self._ctx.opened.get("faults")
        if faults is None:
            raise BenchValueError("the fault layer is off in this run ([faults] enabled = false)")
        if isinstance(req, CommFault):
            faults.add(req.fault, station)
        else:
            faults.clear(req.name, station)
