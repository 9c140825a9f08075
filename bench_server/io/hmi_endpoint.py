"""The web HMI: pages, a JSON API and a WebSocket stream, on aiohttp (docs/hmi.md).

It serves the static pages of :mod:`bench_server.hmi` and

* ``GET /api/info``: the run's static facts (:mod:`~bench_server.io.hmi_info`);
* ``GET /api/status``: the whole ``status`` reply, as the control socket gives it;
* ``GET /api/shift``: the last shift's traces (404 before the first);
* ``GET /ws``: the stream (:mod:`~bench_server.io.hmi_stream`): ``sample`` messages at
  ``rate_hz``, ``timing`` batches five times a second, ``status`` once a second, ``shift``
  when one has ended; ``?topics=sample,status`` chooses (default: all);
* ``POST /api/control``: a control request (the control socket's JSON: pause, resume,
  reset, inject_fault, comm_fault, comm_clear) with the run's token in ``X-Bench-Token``;
  without it: 403 and nothing changes.

It reads only what the cycle publishes (the station's out-ports, or the mirror's in the
split mode) and sends control requests through the same inbox as the control socket. The
cycle never waits for a browser: each client has a bounded queue that drops its oldest
message when full (counted), and its own task that sends; a stalled browser stalls only
that task.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import secrets
import socket
import time
from collections import deque
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from bench_server.config.requests import parse_request
from bench_server.io import hmi_stream
from bench_server.io.endpoint import Endpoint, cancel, cannot_listen
from bench_server.io.hmi_info import info
from bench_server.io.inbox import Inbox
from bench_server.station.requests import CommClear, CommFault, InjectFault, Pause, Reset, Resume

if TYPE_CHECKING:
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station

#: the stream's message types; a client names those it wants: ``/ws?topics=sample,status``
TOPICS = frozenset({"sample", "timing", "status", "shift"})
#: the pages, each ``static/<name>.html``
PAGES = ("overview", "timing", "control", "shift")
#: the control requests the HMI takes (the others are the control socket's)
ACTIONS = (Pause, Resume, Reset, InjectFault, CommFault, CommClear)
#: cycles' timing records per ``timing`` message, in seconds
TIMING_PERIOD_S = 0.2
#: the ``status`` message's period (s)
STATUS_PERIOD_S = 1.0
TOKEN_HEADER = "X-Bench-Token"
#: bytes a slow browser's connection may hold in the kernel and in user space, each
BUFFER_BYTES = 16384
#: WebSocket ping period; a browser that answers none within half of it is disconnected
HEARTBEAT_S = 10.0


def _small_buffers(request: web.Request) -> None:
    """Keep a browser's send buffers small, so that a stalled one shows up as back-pressure.

    Without this, loopback's send buffer autotuning takes megabytes before the writer waits.
    """
    transport = request.transport
    if transport is None:
        return
    sock = transport.get_extra_info("socket")
    if sock is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, BUFFER_BYTES)
    transport.set_write_buffer_limits(high=BUFFER_BYTES)


def static_dir() -> Path:
    """Return the folder of the HMI's static files."""
    return Path(str(resources.files("bench_server.hmi") / "static"))


class Client:
    """One browser's WebSocket: a bounded queue and the task that empties it.

    :param ws: the prepared WebSocket.
    :param maxlen: messages it may fall behind by; beyond, the oldest are dropped.
    """

    def __init__(
        self, ws: web.WebSocketResponse, request: web.Request, maxlen: int, topics: frozenset[str]
    ) -> None:
        """Nothing sent yet; :meth:`run` sends."""
        self.ws = ws
        self.topics = topics
        self.request = request
        self.queue: deque[str] = deque(maxlen=maxlen)
        self.wake = asyncio.Event()
        self.sent = self.bytes = self.dropped = 0
        self.since = time.monotonic()

    def put(self, msg: str) -> None:
        """Queue one message without waiting (the oldest goes if the queue is full)."""
        if len(self.queue) == self.queue.maxlen:
            self.dropped += 1
        self.queue.append(msg)
        self.wake.set()

    async def run(self) -> None:
        """Send what is queued, as fast as the browser takes it, until cancelled or gone."""
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.queue:
                msg = self.queue.popleft()
                try:
                    await self.ws.send_str(msg)
                except (ConnectionError, RuntimeError):  # the browser went away mid-send
                    return
                self.sent += 1
                self.bytes += len(msg)

    def held_bytes(self) -> int:
        """Bytes held for this browser: its queue and the connection's write buffer."""
        transport = self.request.transport
        buffered = transport.get_write_buffer_size() if transport is not None else 0
        return sum(len(m) for m in self.queue) + buffered

    def counters(self) -> dict[str, Any]:
        """Messages and bytes sent, dropped, queued and held, and the connection's age."""
        return {
            "sent": self.sent, "bytes": self.bytes, "dropped": self.dropped,
            "queued": len(self.queue), "held_bytes": self.held_bytes(),
            "age_s": round(time.monotonic() - self.since, 1),
        }  # fmt: skip


class HmiKind(Endpoint):
    """The ``hmi`` endpoint kind (see the module)."""

    name = "hmi"
    status_path = ("hmi",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the server binds in :meth:`open`."""
        self._ctx = ctx
        self._cfg = ctx.cfg.hmi
        self.token = self._cfg.token or secrets.token_urlsafe(24)
        params = ctx.station.params
        self._decimation = max(1, round(1.0 / (self._cfg.rate_hz * params.cycle_s)))
        self._timing_every = max(1, round(TIMING_PERIOD_S / params.cycle_s))
        gears = {frozenset(g.elements): name for name, g in params.train.gears.items()}
        self.shift = hmi_stream.ShiftCapture(
            tuple(params.train.element_names), params.cycle_s, gears
        )
        self._timing = hmi_stream.TimingBatch()
        self.clients: dict[int, Client] = {}
        self._inbox: Inbox | None = None  # own inbox: only without the control socket
        self._runner: web.AppRunner | None = None
        self._tasks: list[asyncio.Task[Any]] = []
        self._info: dict[str, Any] | None = None
        self._last_status: str | None = None
        self.address = f"http://{self._cfg.host}:{self._cfg.port}/"
        self.requests = self.refused = self.ws_connections = self.ws_refused = 0
        self.dropped_gone = 0  # dropped for clients that have gone

    # -- the server ------------------------------------------------------------------------
    async def open(self) -> None:
        """Bind the HTTP server; start the status task."""
        control: Any = self._ctx.opened.get("control")
        inbox: Inbox = control.inbox if control is not None else Inbox(self._ctx)
        self._inbox = None if control is not None else inbox  # drained here, else by control
        self._handle = inbox.handle
        app = web.Application(client_max_size=65536)
        app.router.add_get("/", self._root)
        for page in PAGES:
            app.router.add_get(f"/{page}", self._page)
        app.router.add_static("/static", static_dir(), follow_symlinks=False)
        app.router.add_get("/api/info", self._api_info)
        app.router.add_get("/api/status", self._api_status)
        app.router.add_get("/api/shift", self._api_shift)
        app.router.add_post("/api/control", self._api_control)
        app.router.add_get("/ws", self._ws)
        runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        host, port = self._cfg.host, self._cfg.port
        site = web.TCPSite(runner, host, port, reuse_port=False)
        try:
            await site.start()
        except OSError as err:
            await runner.cleanup()
            raise cannot_listen("hmi.port", "the HMI", f"{host}:{port}", err) from err
        self._runner = runner
        bound = runner.addresses[0]
        shown = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
        self.address = f"http://{shown}:{bound[1]}/"
        self._tasks.append(asyncio.create_task(self._statuses(), name="hmi-status"))

    def _endpoints(self) -> dict[str, str]:
        return {n: ep.describe() for n, ep in self._ctx.opened.items() if n != "hmi"}

    async def _root(self, request: web.Request) -> web.StreamResponse:
        raise web.HTTPFound("/overview")

    async def _page(self, request: web.Request) -> web.StreamResponse:
        name = request.path.strip("/")
        return web.FileResponse(static_dir() / f"{name}.html")

    async def _api_info(self, request: web.Request) -> web.StreamResponse:
        if self._info is None:
            self._info = info(self._ctx.cfg, self._ctx.station, self._endpoints())
        return web.json_response(self._info, dumps=hmi_stream.dumps)

    async def _status(self) -> dict[str, Any]:
        remote = self._ctx.remote
        if remote is not None:
            return await remote.full_status(None)  # type: ignore[no-any-return]
        return self._ctx.full_status()

    async def _api_status(self, request: web.Request) -> web.StreamResponse:
        return web.json_response(await self._status(), dumps=hmi_stream.dumps)

    async def _api_shift(self, request: web.Request) -> web.StreamResponse:
        if self.shift.last is None:
            return web.json_response({"error": "no shift yet"}, status=404)
        return web.json_response(self.shift.last, dumps=hmi_stream.dumps)

    def _reply(self, status: int, ok: bool, payload: Any) -> web.Response:
        body = json.dumps({"ok": ok, "result" if ok else "error": payload}, default=str)
        return web.Response(status=status, text=body, content_type="application/json")

    async def _api_control(self, request: web.Request) -> web.StreamResponse:
        """Apply one control request carrying the token; 403 without it, 400 if refused."""
        self.requests += 1
        given = request.headers.get(TOKEN_HEADER, "")
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            self.refused += 1
            why = "no token" if not given else "wrong token"
            return self._reply(403, False, f"{why}: control needs the run's {TOKEN_HEADER}")
        try:
            req = parse_request(await request.read())
        except ValueError as err:
            self.refused += 1
            return self._reply(400, False, str(err))
        if not isinstance(req, ACTIONS):
            self.refused += 1
            return self._reply(400, False, f"{req.cmd} is not an HMI action (the control socket's)")
        try:
            async with asyncio.timeout(self._ctx.cfg.control.reply_timeout_s):
                result = await self._handle(req)
        except TimeoutError:
            self.refused += 1
            return self._reply(503, False, "not applied in time")
        except ValueError as err:
            self.refused += 1
            return self._reply(400, False, str(err))
        return self._reply(200, True, result)

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        """Stream to one browser until it goes away."""
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            self.ws_refused += 1  # another site's page: no stream (cross-site WebSocket)
            raise web.HTTPForbidden(text="cross-origin WebSocket refused")
        asked = request.query.get("topics")
        topics = TOPICS if asked is None else frozenset(asked.split(",")) - {""}
        if not topics <= TOPICS:
            self.ws_refused += 1
            known = ", ".join(sorted(TOPICS))
            raise web.HTTPBadRequest(text=f"unknown topics {sorted(topics - TOPICS)}; {known}")
        if len(self.clients) >= self._cfg.max_clients:
            self.ws_refused += 1
            raise web.HTTPServiceUnavailable(text="too many HMI clients")
        ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S, compress=False, max_msg_size=4096,
                                   writer_limit=BUFFER_BYTES)  # fmt: skip
        _small_buffers(request)
        await ws.prepare(request)
        self.ws_connections += 1
        client = Client(ws, request, self._cfg.queue_messages, topics)
        self.clients[id(client)] = client
        if self._last_status is not None and "status" in topics:
            client.put(self._last_status)
        if self.shift.last is not None and "shift" in topics:
            client.put(hmi_stream.dumps({"type": "shift", "shift": self.shift.last}))
        sender = asyncio.create_task(client.run(), name="hmi-client")
        try:
            async for msg in ws:  # the browser sends nothing we act on
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.pop(id(client), None)
            self.dropped_gone += client.dropped
            await cancel(sender)
        return ws

    async def _statuses(self) -> None:
        """Once a second while a browser is connected: the status and the request rates."""
        before: tuple[float, dict[str, float]] | None = None
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            if not self._wants("status"):
                before = None
                continue
            status = await self._status()
            now, counts = time.monotonic(), hmi_stream.counters(status)
            counts["hmi"] = float(sum(c.sent for c in self.clients.values()))
            rates = hmi_stream.rates(before[1], counts, now - before[0]) if before else {}
            before = (now, counts)
            self._last_status = hmi_stream.dumps({
                "type": "status", "status": status, "rates": rates, "hmi": self.status(),
            })  # fmt: skip
            self._broadcast("status", self._last_status)

    def _wants(self, topic: str) -> bool:
        return any(topic in c.topics for c in self.clients.values())

    def _broadcast(self, topic: str, msg: str) -> None:
        for c in self.clients.values():
            if topic in c.topics:
                c.put(msg)

    # -- the cycle's side ------------------------------------------------------------------
    def drain(self, station: Station) -> None:
        """Apply the HMI's queued control requests (only without the control socket)."""
        if self._inbox is not None:
            self._inbox.drain(station)

    def emit(self, station: Station, k: int) -> None:
        """Capture the shift; with a browser connected, queue the samples and timing."""
        out = station.last
        if out is None:
            return
        gear = station.tcu.gear
        shift = self.shift.update(out, gear)
        if not self.clients:
            return
        if shift is not None and self._wants("shift"):
            self._broadcast("shift", hmi_stream.dumps({"type": "shift", "shift": shift}))
        rec = self._ctx.timing()
        if rec is not None and self._wants("timing"):
            self._timing.add(rec)
            if len(self._timing) >= self._timing_every:
                self._broadcast("timing", hmi_stream.dumps(self._timing.take()))
        if k % self._decimation == 0 and self._wants("sample"):
            sample = hmi_stream.sample_message(out, k, station.paused, gear)
            self._broadcast("sample", hmi_stream.dumps(sample))

    def status(self) -> dict[str, Any]:
        """Clients and their counters, control requests taken and refused."""
        return {
            "clients": len(self.clients), "connections": self.ws_connections,
            "ws_refused": self.ws_refused, "control_requests": self.requests,
            "control_refused": self.refused, "shifts": self.shift.shifts,
            "dropped": self.dropped_gone + sum(c.dropped for c in self.clients.values()),
            "per_client": [c.counters() for c in self.clients.values()],
        }  # fmt: skip

    def describe(self) -> str:
        """Return the address and the control page with the run's token."""
        return f"{self.address} (control: {self.address}control?token={self.token})"

    async def close(self) -> None:
        """Close every browser's WebSocket (going away), then the server."""
        for task in self._tasks:
            await cancel(task)
        for c in list(self.clients.values()):
            with contextlib.suppress(Exception):
                async with asyncio.timeout(0.5):
                    await c.ws.close(code=1001, message=b"server stops")
            if c.request.transport is not None:
                c.request.transport.abort()  # a stalled browser never takes the close frame
        if self._runner is not None:
            runner, self._runner = self._runner, None
            await runner.cleanup()


def make(ctx: EndpointContext) -> HmiKind:
    """Registry factory of the ``hmi`` kind."""
    return HmiKind(ctx)
