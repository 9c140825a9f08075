"""The split mode, endpoint side: every endpoint in a process of its own, beside the cycle.

:func:`main` is the endpoint process (started by
:class:`~bench_server.processes.bridge.CycleBridge`).  It opens the configured endpoints against
a :class:`~bench_server.processes.mirror.StationMirror` and then, on its event loop:

* takes the cycle's messages as they come: ``tx`` (the due CAN frames, sent at once),
  ``out`` (the cycle's outputs: every endpoint *emits* them) and the replies to requests;
* *drains* every endpoint just before each of the cycle's deadlines (``LEAD_NS``) and sends
  the batch, so what arrived by then reaches the cycle at that deadline;
* forwards control requests at once and answers them when the cycle has applied them.

It ends on SIGTERM (from the cycle process, or when that process dies: ``PR_SET_PDEATHSIG``),
closing every endpoint (recordings and event logs flushed), and sends its final counters.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import itertools
import os
import pickle
import signal
import socket
import sys
import time
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import BenchValueError, ConfigError
from bench_server.io import endpoint
from bench_server.io.supervisor import Supervisor
from bench_server.processes.bridge import MAX_MESSAGE
from bench_server.processes.mirror import StationMirror
from bench_server.runtime.timerfd import open_timer

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig

#: drain this long before each deadline (what arrived by then is that cycle's)
LEAD_NS = 200_000
_PR_SET_PDEATHSIG = 1


class Remote:
    """The cycle, as the endpoints ask it: requests with replies, commands, stop."""

    def __init__(self, sock: socket.socket) -> None:
        """Send on ``sock`` (the endpoint process' end of the pair)."""
        self.sock = sock
        self._ids = itertools.count(1)
        self.pending: dict[int, asyncio.Future[Any]] = {}
        self.sent = self.dropped = 0

    def send(self, msg: tuple[Any, ...]) -> None:
        """Send without waiting (a full queue: dropped and counted)."""
        try:
            self.sock.send(pickle.dumps(msg, protocol=5))
        except OSError:  # full (BlockingIOError), or the cycle process is gone
            self.dropped += 1
        else:
            self.sent += 1

    async def request(self, req: Any) -> dict[str, Any]:
        """Have the cycle apply ``req`` (None: nothing) and return its part of the status.

        :raises BenchValueError: the station refused the request.
        """
        rid = next(self._ids)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self.pending[rid] = fut
        self.send(("req", rid, req))
        try:
            return await fut  # type: ignore[no-any-return]
        finally:
            self.pending.pop(rid, None)

    def replied(self, replies: list[tuple[int, bool, Any]]) -> None:
        """Resolve the requests the cycle answered."""
        for rid, ok, payload in replies:
            fut = self.pending.get(rid)
            if fut is None or fut.done():
                continue
            if ok:
                fut.set_result(payload)
            else:
                fut.set_exception(BenchValueError(payload))


class EndpointProcess:
    """The endpoint process' state: mirror, endpoints, sockets, the drain timer."""

    def __init__(self, spec: dict[str, Any]) -> None:
        """Build the mirror from the configuration; connect the sockets."""
        from bench_server.config.plant import load_bench_params
        from bench_server.config.station import build_image, build_matrix
        from bench_server.runtime.seqlock import Seqlock

        self.spec = spec
        cfg: BenchConfig = spec["cfg"]
        self.cfg = cfg
        path = spec["config_path"]
        params = load_bench_params(cfg, path)
        matrix = build_matrix(cfg, params, path) if cfg.can.enabled else None
        names = spec["names"]
        block = Seqlock(len(names), spec["block"]) if spec["block"] is not None else None
        image = build_image(cfg, path, params)[0] if block is not None else None
        self.mirror = StationMirror(params, image, matrix, block, spec["names"])
        self.sock = socket.socket(fileno=spec["fd"])
        self.sock.setblocking(False)
        self.remote = Remote(self.sock)
        self.sup = Supervisor(grace_s=2.0)
        self.grid: tuple[int, int] | None = spec["grid"]
        self.done: asyncio.Future[None] | None = None
        self.timer: Any = None
        self.can: Any = None
        self.doip: Any = None
        self.drains = self.late_drains = 0

    # -- the endpoint context's hooks ------------------------------------------------------
    def stop(self) -> None:
        """Stop the bench (the cycle process stops, then ends this one)."""
        self.remote.send(("stop",))

    async def full_status(self, req: Any = None) -> dict[str, Any]:
        """Have the cycle apply ``req`` (None: none); return the whole ``status`` reply.

        :raises BenchValueError: the station refused the request.
        """
        out = await self.remote.request(req)
        out["plc"]["fieldbus"] = {}
        matrix = out["processes"].pop("matrix", None)  # stepped there, not here
        self.sup.status_into(out)
        if isinstance(out.get("can"), dict):
            out["can"]["matrix"] = matrix
        out["processes"]["endpoint_process"] = {
            "drains": self.drains, "late_drains": self.late_drains,
            "sent": self.remote.sent, "dropped": self.remote.dropped,
            "torn_retries": self.mirror.torn_retries,
        }  # fmt: skip
        return out

    def due(self) -> float | None:
        """Wall-clock time by which what arrives is the next cycle's (None: no grid yet)."""
        if self.grid is None:
            return None
        first, period = self.grid
        now = time.monotonic_ns()
        n = max(0, (now - first) // period + 1)
        return time.time() + (first + (n + 1) * period - now) / 1e9

    # -- the loop --------------------------------------------------------------------------
    def on_down(self) -> None:
        """Take every message the cycle sent."""
        m = self.mirror
        while True:
            try:
                raw = self.sock.recv(MAX_MESSAGE)
            except BlockingIOError:
                return
            except OSError:
                raw = b""
            if not raw:  # the cycle process is gone: end (PR_SET_PDEATHSIG may be late)
                if self.done is not None and not self.done.done():
                    self.done.set_result(None)
                return
            msg = pickle.loads(raw)
            kind = msg[0]
            if kind == "tx":
                if self.can is not None:
                    self.can.send_due(msg[2], self._deadline(msg[1]))
                    if msg[3]:  # UDS responses: sent now, as the CAN endpoint sends its own
                        m.uds_out.extend(msg[3])
                        self.can.emit(m, msg[1])
                if msg[4] and self.doip is not None:  # a DoIP tester's: sent now too
                    m.uds_routed.extend(msg[4])
                    self.doip.send_routed(m)
            elif kind == "out":
                m.update(msg)
                replies = msg[10]
                if replies:
                    self.remote.replied(replies)
                self.sup.emit(m, msg[1])  # type: ignore[arg-type]
            elif kind == "grid":
                self.grid = (msg[1], msg[2])
                self._arm()

    def _deadline(self, k: int) -> int | None:
        """Return cycle ``k``'s deadline (monotonic ns; None: no grid yet)."""
        return None if self.grid is None else self.grid[0] + k * self.grid[1]

    def _sent_until(self, half_ns: int) -> int | None:
        """Return the end of the last cycle whose outputs came (held CAN frames go up to it).

        A drain must not send a held frame before the due frames of an earlier cycle that are
        still on their way here: the order on the bus stays the cycles' order.
        """
        d = self._deadline(self.mirror.k)
        return None if d is None else d + half_ns

    def _arm(self) -> None:
        if self.grid is None or self.timer is None:
            return
        first, period = self.grid
        now = time.monotonic_ns()
        n = max(0, (now + LEAD_NS - first) // period + 1)
        self.timer.arm_at(first + n * period - LEAD_NS)

    def on_timer(self) -> None:
        """Drain every endpoint and send the batch; arm for the next deadline."""
        self.timer.consume()
        self.on_down()  # what the cycle sent first
        self.drains += 1
        if self.grid is not None:
            first, period = self.grid
            if (time.monotonic_ns() - first + LEAD_NS) % period > LEAD_NS:
                self.late_drains += 1  # woke past the deadline: the batch is the next cycle's
        try:
            self.sup.drain(self.mirror)  # type: ignore[arg-type]
        except Exception as err:  # an endpoint failed (a CAN bus went down): stop the bench
            print(f"bench-server: endpoint failed: {type(err).__name__}: {err}", file=sys.stderr)
            self.stop()
        cmds = self.mirror.take_commands()
        if cmds:
            self.remote.send(("in", cmds))
        self._arm()

    async def serve(self) -> None:
        """Open the endpoints, report ready, run until SIGTERM, close, report the end."""
        loop = asyncio.get_running_loop()
        self.done = done = loop.create_future()

        def end() -> None:
            if not done.done():
                done.set_result(None)

        loop.add_signal_handler(signal.SIGTERM, end)
        cfg, spec = self.cfg, self.spec
        n = spec["restart"]
        log = spec["timing_log"]
        if n and log is not None:  # a restarted process must not overwrite the first's files
            log = f"{log}.restart{n}"
        if n and cfg.record.dir is not None:
            cfg = cfg.model_copy(
                update={
                    "record": cfg.record.model_copy(update={"dir": f"{cfg.record.dir}/restart{n}"})
                }
            )
        ctx = endpoint.EndpointContext(
            cfg, self.mirror, spec["config_path"], self.stop, self.full_status,  # type: ignore[arg-type]
            lambda: self.mirror.timing, self.due,
        )  # fmt: skip
        ctx.timing_log = log
        ctx.remote = self
        options: dict[str, Any] = {}
        async with self.sup:
            try:
                for kind in endpoint.enabled(cfg, log):
                    ep = endpoint.make(kind, ctx)
                    await self.sup.start(ep)
                    ctx.opened[kind] = ep
                    options[kind] = {"effective": True, "detail": ep.describe()}
            except ConfigError as err:
                self.remote.send(("failed", (err.source, err.field, err.reason)))
                return
            self.can = ctx.opened.get("can")
            self.doip = ctx.opened.get("doip")
            if self.can is not None and self.can.impairer is not None:
                half = self.can.impairer.half_ns
                self.can.sent_until = lambda: self._sent_until(half)
            self.timer, _why = open_timer()
            fd = self.sock.fileno()
            loop.add_reader(fd, self.on_down)
            if self.timer is not None:
                loop.add_reader(self.timer.fd, self.on_timer)
            self.remote.send(("ready", options, self.sup.describe()))
            self._arm()
            self.on_down()
            await self.done
            loop.remove_reader(fd)
            if self.timer is not None:
                loop.remove_reader(self.timer.fd)
                self.timer.close()
        self.remote.send(("final", self._final()))

    def _final(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        self.sup.status_into(out)
        return out


def _die_with_parent() -> None:
    """Get SIGTERM when the cycle process dies (Linux), so that files are flushed."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:  # not Linux: the parent's close() ends this process
        pass


def _off_the_cycle(cycle_cpus: tuple[int, ...]) -> None:
    """Run as an ordinary process, off the cycle's CPUs (a restart inherits the cycle's)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    rest = set(range(os.cpu_count() or 1)) - set(cycle_cpus)
    if cycle_cpus and rest:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(0, rest)


def main(spec: dict[str, Any]) -> None:
    """Run the endpoint process (the target of the cycle process' child)."""
    _die_with_parent()
    _off_the_cycle(spec["cycle_cpus"])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the cycle, which stops us
    proc = EndpointProcess(spec)
    loop_factory = None
    if proc.cfg.runtime.realtime.event_loop == "uvloop":
        try:
            import uvloop

            loop_factory = uvloop.new_event_loop
        except ImportError:  # pragma: no cover - pinned
            pass
    try:
        with asyncio.Runner(loop_factory=loop_factory) as runner:
            runner.run(proc.serve())
    finally:
        proc.sock.close()


if __name__ == "__main__":
    main(pickle.load(sys.stdin.buffer))
