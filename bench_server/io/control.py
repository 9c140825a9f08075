"""ZeroMQ REP control endpoint: JSON requests validated by pydantic, JSON replies.

Requests (one JSON object, ``cmd`` selects the command)::

    {"cmd": "status"}
    {"cmd": "pause"}            {"cmd": "resume"}
    {"cmd": "reset", "gear": "3", "output_speed_rad_s": 100.0}   (both optional)
    {"cmd": "set_param", "name": "input_torque_nm", "value": 80.0}
    {"cmd": "inject_fault", "fault": "<name>", "element": "K81", "value": 0.7}
    {"cmd": "comm_fault", "fault": {"endpoint": "modbus", "kind": "delay", "delay_ms": 5}}
    {"cmd": "comm_clear", "name": "modbus.delay"}          ("*": every fault)
    {"cmd": "stop"}

Replies: ``{"ok": true, "result": {...}}`` or ``{"ok": false, "error": "..."}``.  Garbage
(not UTF-8, not JSON, unknown command, wrong types) gets an error reply; the socket keeps
serving.  The handler that applies a request runs in the server's cycle (single writer).
"""

from __future__ import annotations

import asyncio
import json
from typing import TYPE_CHECKING, Any

import zmq
import zmq.asyncio

from bench_server.config.requests import parse_request
from bench_server.io.endpoint import Endpoint, cancel, cannot_listen
from bench_server.io.inbox import Inbox
from bench_server.station.requests import (
    InjectFault,
    Pause,
    Request,
    Reset,
    Resume,
    SetParam,
    Status,
    Stop,
)

if TYPE_CHECKING:
    from collections.abc import Awaitable, Callable

    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station

__all__ = [
    "ControlServer", "InjectFault", "Pause", "Request", "Reset", "Resume", "SetParam", "Status",
    "Stop", "parse_request", "reply_bytes",
]  # fmt: skip


def reply_bytes(ok: bool, payload: Any) -> bytes:
    """Encode a reply."""
    key = "result" if ok else "error"
    return json.dumps({"ok": ok, key: payload}, allow_nan=False, default=str).encode()


class ControlServer:
    """REP socket served by an asyncio task.

    :param endpoint: bind address, e.g. ``tcp://127.0.0.1:5557``.
    :param handler: applies a valid request, returns the result (raise ``ValueError`` to
        reply with an error).
    :param timeout_s: longest wait for the handler.
    :param on_stop: called after the reply to a ``stop`` request has been sent.
    """

    def __init__(
        self,
        endpoint: str,
        handler: Callable[[Request], Awaitable[dict[str, Any]]],
        timeout_s: float = 1.0,
        on_stop: Callable[[], None] | None = None,
    ) -> None:
        """Bind the socket."""
        self._ctx = zmq.asyncio.Context.instance()
        self._sock = self._ctx.socket(zmq.REP)
        self._sock.setsockopt(zmq.LINGER, 500)  # let the last reply (to "stop") go out
        self._sock.setsockopt(zmq.MAXMSGSIZE, 65536)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError:
            self._sock.close(0)
            raise
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self._handler = handler
        self._timeout = timeout_s
        self._on_stop = on_stop
        self.requests = 0
        self.errors = 0
        self._stop_after_reply = False
        self._closed = False

    async def _answer(self, raw: bytes) -> bytes:
        try:
            req = parse_request(raw)
        except ValueError as err:
            self.errors += 1
            return reply_bytes(False, str(err))
        try:
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancellation
            # that arrives as the handler completes, and the serve task would never end
            async with asyncio.timeout(self._timeout):
                result = await self._handler(req)
        except ValueError as err:
            self.errors += 1
            return reply_bytes(False, str(err))
        except TimeoutError:
            self.errors += 1
            return reply_bytes(False, f"not applied within {self._timeout} s")
        self._stop_after_reply = isinstance(req, Stop)
        return reply_bytes(True, result)

    async def serve(self) -> None:
        """Answer requests until cancelled."""
        while True:
            frames = await self._sock.recv_multipart()
            self.requests += 1
            raw = frames[0] if len(frames) == 1 else b"<multipart>"
            self._stop_after_reply = False
            await self._sock.send(await self._answer(raw))
            if self._stop_after_reply and self._on_stop is not None:
                self._on_stop()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close(0)


class ControlKind(Endpoint):
    """The ``control`` endpoint kind: requests queued for the cycle, applied by the station.

    ``status`` and ``stop`` are answered at once (``stop`` stops the server after the
    reply); every other request waits for the next cycle, which applies it (the single
    writer) and answers with the whole status.
    """

    name = "control"

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the socket binds in :meth:`open`."""
        self._cfg = ctx.cfg.control
        self._ctx = ctx
        self.server: ControlServer | None = None
        self._task: asyncio.Task[None] | None = None
        self.inbox = Inbox(ctx)

    async def handle(self, req: Request) -> dict[str, Any]:
        """Queue a request for the cycle and wait for its result."""
        return await self.inbox.handle(req)

    async def open(self) -> None:
        """Bind the REP socket and serve it."""
        c = self._cfg
        try:
            self.server = ControlServer(c.endpoint, self.handle, c.reply_timeout_s, self._ctx.stop)
        except zmq.ZMQError as err:
            raise cannot_listen("control.endpoint", "control", c.endpoint, err) from err
        self._task = asyncio.create_task(self.server.serve(), name="control")

    def drain(self, station: Station) -> None:
        """Apply the queued requests in order; answer each (a refusal is its error)."""
        self.inbox.drain(station)

    def describe(self) -> str:
        """Return the bound address."""
        return self.server.endpoint if self.server is not None else self._cfg.endpoint

    async def close(self) -> None:
        """Stop serving; close the socket."""
        task, self._task = self._task, None
        await cancel(task)
        if self.server is not None:
            self.server.close()


def make(ctx: EndpointContext) -> ControlKind:
    """Registry factory of the ``control`` kind."""
    return ControlKind(ctx)
