"""ZeroMQ REP control endpoint: JSON requests validated by pydantic, JSON replies.

Requests (one JSON object, ``cmd`` selects the command)::

    {"cmd": "status"}
    {"cmd": "pause"}            {"cmd": "resume"}
    {"cmd": "reset", "gear": "3", "output_speed_rad_s": 100.0}   (both optional)
    {"cmd": "set_param", "name": "input_torque_nm", "value": 80.0}
    {"cmd": "inject_fault", "fault": "<name>", "element": "K81", "value": 0.7}
    {"cmd": "stop"}

Replies: ``{"ok": true, "result": {...}}`` or ``{"ok": false, "error": "..."}``.  Garbage
(not UTF-8, not JSON, unknown command, wrong types) gets an error reply; the socket keeps
serving.  The handler that applies a request runs in the server's cycle (single writer).
"""

from __future__ import annotations

import asyncio
import json
from typing import TYPE_CHECKING, Annotated, Any, Literal

import zmq
import zmq.asyncio
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

if TYPE_CHECKING:
    from collections.abc import Awaitable, Callable


class _Req(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Status(_Req):
    """Report the server state."""

    cmd: Literal["status"]


class Pause(_Req):
    """Stop stepping the plant (the cycle and telemetry go on)."""

    cmd: Literal["pause"]


class Resume(_Req):
    """Step the plant again."""

    cmd: Literal["resume"]


class Reset(_Req):
    """Reset the plant to rest, or rolling in a gear."""

    cmd: Literal["reset"]
    gear: str | None = None
    output_speed_rad_s: float = 0.0


class SetParam(_Req):
    """Set one plant input (names in the README)."""

    cmd: Literal["set_param"]
    name: str
    value: float | bool | str


class InjectFault(_Req):
    """Make the unit under test defective (``bench_server.plant.defects``); ``none`` heals it."""

    cmd: Literal["inject_fault"]
    fault: str
    element: str | None = None
    value: float | None = None


class Stop(_Req):
    """Stop the server cleanly."""

    cmd: Literal["stop"]


Request = Annotated[
    Status | Pause | Resume | Reset | SetParam | InjectFault | Stop, Field(discriminator="cmd")
]
_ADAPTER: TypeAdapter[Request] = TypeAdapter(Request)


def parse_request(raw: bytes) -> Request:
    """Validate one request.

    :raises ValueError: with a human-readable reason.
    """
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"not a JSON request: {err}") from err
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "request"
        raise ValueError(f"{where}: {first['msg']}") from err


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
