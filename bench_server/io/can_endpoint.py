"""CAN endpoint: a python-can bus, a bounded receive queue, ISO-TP channels for the cycle.

Reception: on a bus with a file descriptor (socketcan) a reader on the event loop takes
*every* frame waiting in the socket each time it is readable -- python-can's
:class:`can.Notifier` would take one per loop pass, one per cycle when the cycle runs late
(a slow host, a TCG guest): the socket overflowed, the kernel dropped the newer frames and
one command message of a pair went stale (the TCU timed out); other interfaces keep the
notifier's thread, which reads as fast as frames come.  Every frame lands in a bounded deque:
when it is full the oldest frames are dropped and counted (``rx_overflow``), so a burst
neither stalls the cycle nor grows memory.  A listener error or a dead interface is recorded
in :attr:`CanEndpoint.failure` and the server stops on it (python-can#1912, #1865 show how
such errors otherwise vanish).  Transmission happens from the cycle with a zero timeout;
failed sends are counted.

UDS rides on :class:`~bench_server.io.isotp_channel.IsoTpChannel` (can-isotp, sans I/O).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from bench_server.core.errors import ConfigError, EndpointError
from bench_server.faults.can import CanImpairer, Protection, UdsImpairer
from bench_server.io.can_frames import split_due, with_data
from bench_server.io.endpoint import Endpoint
from bench_server.io.isotp_channel import IsoTpChannel

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station


@dataclass
class CanCounters:
    """Counters of one endpoint."""

    rx: int = 0
    rx_overflow: int = 0
    tx: int = 0
    tx_errors: int = 0
    errors: list[str] = field(default_factory=list)


class _Listener(can.Listener):
    def __init__(self, endpoint: CanEndpoint) -> None:
        self.endpoint = endpoint

    def on_message_received(self, msg: can.Message) -> None:
        ep = self.endpoint
        if msg.is_error_frame or msg.is_remote_frame:
            return
        if len(ep.queue) == ep.queue.maxlen:
            ep.counters.rx_overflow += 1
        ep.queue.append(msg)
        ep.counters.rx += 1
        if ep.tap is not None:
            ep.tap(msg)

    def on_error(self, exc: Exception) -> None:
        self.endpoint.failure = f"CAN receive failed: {type(exc).__name__}: {exc}"


class CanEndpoint:
    """One CAN bus for the server.

    :param interface: python-can interface (``socketcan``, ``virtual``, ...), passed unchanged.
    :param channel: python-can channel (``vcan0``, ...), passed unchanged.
    :param rx_queue: bound of the receive queue (frames).
    :param kwargs: further python-can bus arguments.
    """

    def __init__(self, interface: str, channel: str, rx_queue: int = 4096, **kwargs: Any) -> None:
        """Open the bus (raises ``can.CanError`` / ``OSError`` on failure)."""
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.queue: collections.deque[can.Message] = collections.deque(maxlen=rx_queue)
        self.counters = CanCounters()
        self.failure: str | None = None
        #: called with every frame received and every frame sent (the recorder); thread-safe
        self.tap: Callable[[can.Message], None] | None = None
        self._notifier: can.Notifier | None = None
        self._reader: tuple[Any, int] | None = None  # (event loop, fd) of the socket reader
        self._closed = False
        #: the fault layer's ``can`` faults on what this node sends (None: the layer is off)
        self.impairer: CanImpairer | None = None

    def start(self, loop: Any = None) -> None:
        """Start receiving (on the given event loop, if any)."""
        listener = _Listener(self)
        try:
            fd = self.bus.fileno()
        except NotImplementedError:
            fd = -1
        if loop is not None and fd >= 0:
            loop.add_reader(fd, self._read_waiting, listener)
            self._reader = (loop, fd)
        else:
            self._notifier = can.Notifier(self.bus, [listener], timeout=0.1, loop=loop)

    def _read_waiting(self, listener: _Listener) -> None:
        """Event loop side: take the frames waiting in the socket (at most a queue's worth)."""
        try:
            for _ in range(self.queue.maxlen or 1):
                msg = self.bus.recv(0)
                if msg is None:
                    return
                listener.on_message_received(msg)
        except Exception as exc:  # a dead interface: recorded, the server stops on it
            self._stop_reader()
            listener.on_error(exc)

    def _stop_reader(self) -> None:
        if self._reader is not None:
            loop, fd = self._reader
            self._reader = None
            loop.remove_reader(fd)

    def drain(self) -> list[can.Message]:
        """Take every received frame (cycle side)."""
        out = list(self.queue)
        self.queue.clear()
        return out

    def send(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> bool:
        """Send one frame without waiting (through the active ``can`` faults, if any).

        Return False (and count) on failure.
        """
        imp = self.impairer
        if imp is not None and (imp.active or imp.held["to_client"]):
            ok = True
            for fid, payload, ext in imp.frame(
                "to_client", arbitration_id, data, None, is_extended_id
            ):
                ok &= self.send_now(fid, payload, bool(ext))
            return ok
        return self.send_now(arbitration_id, data, is_extended_id)

    def send_now(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> bool:
        """Send one frame without waiting and without faults; return False on failure."""
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=is_extended_id)
        try:
            self.bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as err:
            self.counters.tx_errors += 1
            if len(self.counters.errors) < 20:
                self.counters.errors.append(str(err))
            return False
        self.counters.tx += 1
        if self.tap is not None:
            msg.timestamp = time.time()
            self.tap(msg)
        return True

    def close(self) -> None:
        """Stop the notifier and shut the bus down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop_reader()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
        self.bus.shutdown()


class CanKind(Endpoint):
    """The ``can`` endpoint kind: the bus, the station's cyclic frames and UDS over ISO-TP.

    Drain: the frames due go out first (their period jitter is the wake-up jitter alone),
    then each received frame goes to ISO-TP (the UDS request id) or to the station, and the
    complete UDS requests are answered.  Emit: the station's own UDS responses go out,
    ISO-TP sends what is queued.
    """

    name = "can"
    status_path = ("can",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the bus opens in :meth:`open`."""
        self._cfg = ctx.cfg
        self._station = ctx.station
        self.bus: CanEndpoint | None = None
        self.isotp: IsoTpChannel | None = None
        self._due = ctx.due
        self._held: list[can.Message] = []
        self._faults: Any = ctx.opened.get("faults")
        self.impairer: CanImpairer | None = None
        self.uds_impairer: UdsImpairer | None = None
        self._babbler: Any = None
        self._last_due: float | None = None
        #: the split mode: held frames go only up to the last cycle whose frames went (ns)
        self.sent_until: Callable[[], int | None] | None = None

    async def open(self) -> None:
        """Open the bus and start receiving on the running loop."""
        import asyncio

        c = self._cfg.can
        try:
            self.bus = CanEndpoint(c.interface, c.channel, c.rx_queue_frames)
        except Exception as err:  # python-can raises many types for a bad interface/channel
            raise ConfigError(
                "configuration",
                "can.interface",
                f"cannot open {c.interface}:{c.channel}: {type(err).__name__}: {err}",
            ) from err
        self.attach(self.bus)
        self.bus.start(asyncio.get_running_loop())
        if self._faults is not None:
            self._impair(self._faults)

    def _impair(self, faults: Any) -> None:
        """Put the fault layer's ``can`` and ``uds`` faults on this node."""
        mx = self._station.matrix
        prot = {
            fid: Protection(e2e, bits)
            for fid, (e2e, bits) in (mx.protection() if mx is not None else {}).items()
        }
        half = round(self._station.params.cycle_s * 1e9) // 2
        self.impairer = CanImpairer(faults.layer, prot, half)
        self.uds_impairer = UdsImpairer(faults.layer, half)
        assert self.bus is not None
        self.bus.impairer = self.impairer
        faults.hooks.append(self)

    async def fault_started(self, imp: Any) -> None:
        """Open the babbling node at the first ``babble`` fault (its own bus node)."""
        if imp.spec.endpoint == "can" and imp.kind == "babble" and self._babbler is None:
            c = self._cfg.can
            self._babbler = can.Bus(interface=c.interface, channel=c.channel)

    async def fault_ended(self, imp: Any) -> None:
        """Nothing to undo: a fault's end only changes what the next frames get."""

    def attach(self, bus: CanEndpoint) -> None:
        """Use ``bus`` (opened, receiving) and put ISO-TP on it (what :meth:`open` does)."""
        u = self._cfg.uds
        self.bus = bus
        self.isotp = IsoTpChannel(
            bus, u.request_id, u.response_id, {"stmin": u.stmin_ms, "blocksize": u.blocksize}
        )

    def drain(self, station: Station) -> None:
        """Cyclic frames out, received frames in, UDS requests answered."""
        bus, iso = self.bus, self.isotp
        assert bus is not None
        assert iso is not None
        imp = self.impairer
        until = 0
        due = station.tx_due()  # encoded first: held frames go at the point a cycle's own go
        if imp is not None:
            assert self._faults is not None
            until = self._faults.until_ns
            imp.stamp_ns = now = until - imp.half_ns
            last = self.sent_until() if self.sent_until is not None else None
            for fid, data, ext in imp.release("to_client", until if last is None else last):
                bus.send_now(fid, data, bool(ext))
        self.send_due(due)
        if bus.failure is not None:
            raise EndpointError(bus.failure)
        arrived = bus.drain()
        if imp is not None and (imp.active or imp.held["to_bench"]):
            arrived = self._impaired_rx(imp, arrived, until)
        frames, self._held = split_due(self._held + arrived, self._due())
        for msg in frames:
            if not msg.is_extended_id and msg.arbitration_id == iso.rxid:
                iso.feed(msg)
            else:
                station.receive(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
        ui = self.uds_impairer
        if ui is None:
            for payload in iso.process():
                for resp in station.uds_request(payload):
                    iso.send(resp)
            return
        requests = [p for q in iso.process() for p in ui.payload("to_bench", q, now)]
        for payload in ui.release("to_bench", until) + requests:
            for resp in station.uds_request(payload):
                self._uds_send(resp, now)
        for resp in ui.release("to_client", until):
            iso.send(resp)
        if self._babbler is not None and imp is not None:
            for fid, data in imp.babble(station.params.cycle_s * self._periods()):
                try:
                    self._babbler.send(
                        can.Message(arbitration_id=fid, data=data, is_extended_id=False),
                        timeout=0.0,
                    )
                except (can.CanError, OSError):
                    imp.counters["babble_errors"] = imp.counters.get("babble_errors", 0) + 1

    def send_due(self, frames: list[tuple[int, bytes]], deadline_ns: int | None = None) -> None:
        """Send the station's due cyclic frames.

        :param deadline_ns: the split mode: the deadline of the cycle that encoded them; the
            ``can`` faults stamp them with it and first release what is due by then.
        """
        bus, imp = self.bus, self.impairer
        assert bus is not None
        if imp is not None and deadline_ns is not None:
            until = deadline_ns + imp.half_ns
            imp.stamp_ns = deadline_ns
            for fid, data, ext in imp.release("to_client", until):
                bus.send_now(fid, data, bool(ext))
        for fid, payload in frames:
            bus.send(fid, payload)

    def _periods(self) -> int:
        """Return the cycle periods since the last drain (more than one after a late drain)."""
        due, cycle_s = self._due(), self._station.params.cycle_s
        last, self._last_due = self._last_due, due
        return 1 if due is None or last is None else max(1, round((due - last) / cycle_s))

    def _impaired_rx(
        self, imp: CanImpairer, arrived: list[can.Message], until: int
    ) -> list[can.Message]:
        """Return the received frames after the ``to_bench`` faults (held ones first)."""
        out = [with_data(m, d) for _, d, m in imp.release("to_bench", until)]
        for m in arrived:
            for _, d, msg in imp.frame("to_bench", m.arbitration_id, bytes(m.data), None, m):
                out.append(with_data(msg, d))
        return out

    def _uds_send(self, resp: bytes, now: int) -> None:
        """Send one UDS response through the ``uds`` faults."""
        assert self.isotp is not None
        ui = self.uds_impairer
        for r in ui.payload("to_client", resp, now) if ui is not None else [resp]:
            self.isotp.send(r)

    def emit(self, station: Station, k: int) -> None:
        """Send the station's own UDS responses; let ISO-TP send what is queued."""
        iso = self.isotp
        assert iso is not None
        now = self.impairer.stamp_ns if self.impairer is not None else 0
        while station.uds_out:
            self._uds_send(station.uds_out.popleft(), now)
        iso.process()

    def status(self) -> dict[str, Any]:
        """Bus counters, unknown frames and the matrix' counters."""
        assert self.bus is not None
        mx = self._station.matrix
        return {
            **vars(self.bus.counters),
            "unknown_frames": self._station.unknown_frames,
            "matrix": vars(mx.counters) if mx is not None else None,
            "faults": None
            if self.impairer is None
            else {
                **self.impairer.counters,
                "uds": self.uds_impairer.counters if self.uds_impairer is not None else None,
            },
            "socketcand": None,
        }

    def describe(self) -> str:
        """Bus and UDS ids."""
        c, u = self._cfg.can, self._cfg.uds
        return f"{c.interface}:{c.channel}, UDS 0x{u.request_id:03X} -> 0x{u.response_id:03X}"

    async def close(self) -> None:
        """Shut the bus (and the babbling node) down."""
        if self._babbler is not None:
            self._babbler.shutdown()
            self._babbler = None
        if self.bus is not None:
            self.bus.close()


def make(ctx: EndpointContext) -> CanKind:
    """Registry factory of the ``can`` kind."""
    return CanKind(ctx)
