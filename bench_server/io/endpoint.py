"""One interface for every endpoint, and the registry of endpoint kinds.

An endpoint connects the station to the outside world (a bus, a TCP server, a socket, a file).
It is opened once before the first cycle, then in every cycle it *drains* what arrived into
the station's in-ports (before the station steps) and *emits* what the station produced
(after it stepped); it reports its counters (``status``) and one line of what it serves
(``describe``), and it is closed once, in reverse order of opening.

Adding an endpoint kind is one module with a ``make(ctx)`` factory and one entry in
:data:`KINDS`.  The registry names modules, not objects, so that a kind that is switched off
costs no import (OPC UA's library alone takes over a second to import).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import os
import socket
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.config.schema import BenchConfig
    from bench_server.station import Station


class Endpoint:
    """Base of all endpoints; every hook but :meth:`describe` may be left as it is.

    :attr name: the kind's name in the start-up report (``can``, ``modbus``, ...).
    :attr status_path: where :meth:`status` goes in the ``status`` reply (dict keys).
    """

    name: str = "endpoint"
    status_path: tuple[str, ...] = ()

    async def open(self) -> None:
        """Bind, listen or start (before the first cycle).

        :raises ConfigError: naming the configuration field that cannot be served.
        """

    def drain(self, station: Station) -> None:
        """Put what arrived since the last cycle into the station's in-ports."""

    def emit(self, station: Station, k: int) -> None:
        """Take what the station produced in cycle ``k`` from its out-ports."""

    def status(self) -> dict[str, Any] | None:
        """Counters for the ``status`` reply (None: nothing to report)."""
        return None

    def describe(self) -> str:
        """One line: what it serves where (for the start-up report and the ready line)."""
        return self.name

    async def close(self) -> None:
        """Release everything (idempotent, never raises for a peer that went away)."""


class FieldbusKind(Endpoint):
    """A server of the process image (Modbus, OPC UA).

    Its accepted writes, already checked against their tags, go to the PLC's commands.

    :attr server: the protocol server, with ``drain()`` (the accepted ``(tag, value)``
        writes), ``status()`` and ``close()``; set by :meth:`open`.
    """

    server: Any = None

    def drain(self, station: Station) -> None:
        """Return the accepted writes since the last cycle, in order, to the PLC's commands."""
        for tag, v in self.server.drain():
            station.write(tag, v, self.name)

    def status(self) -> dict[str, Any] | None:
        """Return the server's counters."""
        return self.server.status() if self.server is not None else None

    async def close(self) -> None:
        """Stop serving."""
        if self.server is not None:
            await self.server.close()


@dataclass
class EndpointContext:
    """What an endpoint factory may use: configuration, the station and runtime hooks.

    :attr stop: stops the server (after the current cycle).
    :attr full_status: the whole ``status`` reply (runtime, station and endpoints).
    :attr timing: the timing record of the cycle that just ran (None before the first).
    :attr due: the wall-clock time (``time.time()`` seconds) by which what the cycle in
        progress takes in had arrived: the next cycle's deadline (None without a clock).  A
        cycle that runs late to catch up takes in only what had arrived in its own period.
    :attr opened: the endpoints opened so far, by name (a later kind may use an earlier one).
    :attr timing_log: the run's timing log (None: none), where the event log goes beside it.
    :attr remote: the cycle in another process (the split mode; None: the station is here),
        with ``async full_status(req)``: apply a control request there (None: none), then
        return the whole ``status`` reply.
    """

    cfg: BenchConfig
    station: Station
    config_path: str | None
    stop: Callable[[], None]
    full_status: Callable[[], dict[str, Any]]
    timing: Callable[[], Any] = lambda: None
    due: Callable[[], float | None] = lambda: None
    opened: dict[str, Endpoint] = field(default_factory=dict)
    timing_log: str | None = None
    remote: Any = None


#: endpoint kinds in the order they are opened and drained: name -> module with ``make(ctx)``
KINDS: dict[str, str] = {
    "faults": "bench_server.io.faults_endpoint",
    "can": "bench_server.io.can_endpoint",
    "socketcand": "bench_server.io.socketcand",
    "doip": "bench_server.io.doip_endpoint",
    "control": "bench_server.io.control",
    "modbus": "bench_server.io.modbus_endpoint",
    "opcua": "bench_server.io.opcua_endpoint",
    "s7": "bench_server.io.s7_endpoint",
    "hmi": "bench_server.io.hmi_endpoint",
    "telemetry": "bench_server.io.telemetry",
    "record": "bench_server.io.recorder",
    "events": "bench_server.io.events",
}


def cannot_listen(field: str, what: str, address: str, err: BaseException) -> ConfigError:
    """Return the error of an endpoint that cannot bind: which endpoint, where, and why.

    The source is ``configuration``; the CLI replaces it with where the value came from (the
    option, the file or the defaults).
    """
    errno_ = getattr(err, "errno", None)
    cause = os.strerror(errno_).lower() if isinstance(errno_, int) and errno_ > 0 else str(err)
    return ConfigError("configuration", field, f"{what} cannot listen on {address}: {cause}")


def bind_cause(host: str, port: int) -> OSError | None:
    """Why ``host:port`` cannot be bound now (None: it can), for a library that does not say."""
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, port))
    except OSError as err:
        return err
    return None


async def cancel(task: asyncio.Task[Any] | None) -> None:
    """Cancel an endpoint's task and wait until it has ended (None: nothing to do)."""
    if task is not None:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def enabled(cfg: BenchConfig, timing_log: str | None = None) -> list[str]:
    """Return the kinds the configuration switches on, in registry order.

    :param timing_log: the run's timing log (``run_server``'s, None: none); the ``events`` kind
        writes beside it, and into a recording folder.
    """
    on = {
        "faults": cfg.faults.enabled,
        "can": cfg.can.enabled,
        "socketcand": cfg.can.enabled and cfg.socketcand.enabled,
        "doip": cfg.doip.enabled,
        "control": cfg.control.enabled,
        "modbus": cfg.modbus.enabled,
        "opcua": cfg.opcua.enabled,
        "s7": cfg.s7.enabled,
        "hmi": cfg.hmi.enabled,
        "telemetry": cfg.telemetry.enabled,
        "record": cfg.record.dir is not None,
        "events": (timing_log or cfg.record.dir) is not None,
    }
    return [k for k in KINDS if on[k]]


def make(kind: str, ctx: EndpointContext) -> Endpoint:
    """Build (not yet open) the endpoint of ``kind``; imports its module only now.

    :raises ConfigError: if the configuration of that kind cannot be served.
    """
    module = importlib.import_module(KINDS[kind])
    ep: Endpoint = module.make(ctx)
    return ep
