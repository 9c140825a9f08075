"""Starts and stops the endpoints.

Open in registry order, close in reverse, each with a grace timeout, whatever failed between.

Used as ``async with Supervisor(grace_s) as sup: await sup.start(ep) ...``; on leaving (a
normal stop, a failure, a cancellation) every opened endpoint is closed, the last opened
first.  An endpoint whose ``open`` fails is closed too (it may hold half of its resources)
and the error goes on to the caller.
"""

from __future__ import annotations

import asyncio
import sys
from contextlib import AsyncExitStack
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from types import TracebackType

    from bench_server.io.endpoint import Endpoint
    from bench_server.station import Station


class Supervisor:
    """The open endpoints of one run.

    :param grace_s: longest wait for one endpoint's ``close``.
    """

    def __init__(self, grace_s: float = 2.0) -> None:
        """No endpoint yet."""
        self.grace_s = grace_s
        self.endpoints: list[Endpoint] = []
        self._stack = AsyncExitStack()

    async def __aenter__(self) -> Supervisor:
        """Enter the exit stack."""
        await self._stack.__aenter__()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        """Close every endpoint, in reverse order of opening."""
        return bool(await self._stack.__aexit__(exc_type, exc, tb))

    async def start(self, ep: Endpoint) -> None:
        """Open ``ep`` and keep it for the cycle and for closing.

        :raises ConfigError: (from ``ep.open``) after ``ep`` was closed again.
        """
        try:
            await ep.open()
        except BaseException:
            await self._close(ep)
            raise
        self.endpoints.append(ep)
        self._stack.push_async_callback(self._close, ep)

    async def _close(self, ep: Endpoint) -> None:
        try:
            async with asyncio.timeout(self.grace_s):
                await ep.close()
        except TimeoutError:
            print(f"bench-server: {ep.name} did not close within {self.grace_s} s", file=sys.stderr)
        except Exception as err:  # a peer that went away must not stop the others closing
            print(f"bench-server: closing {ep.name} failed: {err}", file=sys.stderr)

    def get(self, name: str) -> Endpoint | None:
        """Return the open endpoint of kind ``name``, if any."""
        return next((ep for ep in self.endpoints if ep.name == name), None)

    def drain(self, station: Station) -> None:
        """Every endpoint's inputs into the station, in registry order."""
        for ep in self.endpoints:
            ep.drain(station)

    def emit(self, station: Station, k: int) -> None:
        """Every endpoint takes the station's outputs of cycle ``k``."""
        for ep in self.endpoints:
            ep.emit(station, k)

    def status_into(self, status: dict[str, Any]) -> None:
        """Put each endpoint's status at its place in ``status``."""
        for ep in self.endpoints:
            st = ep.status()
            if st is None:
                continue
            if not ep.status_path:
                status.update(st)
                continue
            node = status
            for key in ep.status_path[:-1]:
                if not isinstance(node.get(key), dict):
                    node[key] = {}
                node = node[key]
            node[ep.status_path[-1]] = st

    def describe(self) -> dict[str, str]:
        """Report what each endpoint serves, by name."""
        return {ep.name: ep.describe() for ep in self.endpoints}
