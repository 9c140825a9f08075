"""ZeroMQ PUB telemetry that never blocks the cycle.

Messages are two frames, ``[topic, JSON]``; subscribe to ``b"timing"``, ``b"plant"`` or ``b""``.
The socket sets ``SNDHWM`` and ``XPUB_NODROP`` so that a full queue shows up as ``EAGAIN`` on
the non-blocking send instead of a silent drop: every message that does not go out is
counted in :attr:`Publisher.drops`.  A slow or absent subscriber therefore costs the cycle
one failed ``send`` call, nothing more.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import zmq

from bench_server.io.endpoint import Endpoint, cannot_listen

if TYPE_CHECKING:
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station


class Publisher:
    """Non-blocking PUB socket with a drop counter.

    :param endpoint: bind address, e.g. ``tcp://127.0.0.1:5556``.
    :param sndhwm: send high-water mark (messages).
    """

    def __init__(self, endpoint: str, sndhwm: int = 1000) -> None:
        """Bind the socket (a bad or busy address raises ``zmq.ZMQError``)."""
        ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context.instance()
        self._sock = ctx.socket(zmq.PUB)
        self._sock.setsockopt(zmq.SNDHWM, sndhwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.XPUB_NODROP, 1)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError:
            self._sock.close(0)
            raise
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.sent = 0
        self.drops = 0
        self._closed = False

    def publish(self, topic: bytes, payload: dict[str, Any]) -> bool:
        """Send one message without blocking; return False (and count) if it was dropped."""
        data = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
        try:
            self._sock.send_multipart((topic, data), flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            self.drops += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Close without lingering (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close(0)


def plant_message(station: Station, k: int, signals: tuple[str, ...]) -> dict[str, Any]:
    """Return the ``plant`` message of cycle ``k``: chosen signals, per element/shaft by name."""
    out = station.last
    assert out is not None
    train = station.params.train
    msg: dict[str, Any] = {"index": k, "t_s": out.t_s, "paused": station.paused}
    for sig in signals:
        value = getattr(out, sig)
        if sig == "shaft_speeds_rad_s":
            value = dict(zip(train.shaft_names, value, strict=True))
        elif isinstance(value, tuple):
            value = dict(zip(train.element_names, value, strict=True))
        msg[sig] = value
    return msg


class TelemetryKind(Endpoint):
    """The ``telemetry`` endpoint kind.

    ``plant`` messages every n-th cycle, ``timing`` messages in batches of cycle records.
    """

    name = "telemetry"

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the socket binds in :meth:`open`."""
        self._cfg = ctx.cfg.telemetry
        self._timing_of = ctx.timing
        self.publisher: Publisher | None = None
        self._timing: list[tuple[int, int, int, int, int, int]] = []

    async def open(self) -> None:
        """Bind the PUB socket."""
        tc = self._cfg
        try:
            self.publisher = Publisher(tc.endpoint, tc.sndhwm)
        except zmq.ZMQError as err:
            raise cannot_listen("telemetry.endpoint", "telemetry", tc.endpoint, err) from err

    def emit(self, station: Station, k: int) -> None:
        """Publish the cycle's timing record (in batches) and, every n-th cycle, the plant."""
        tc, pub = self._cfg, self.publisher
        assert pub is not None
        rec = self._timing_of()
        if rec is not None:
            self._timing.append(
                (rec.index, rec.latency_ns, rec.exec_ns, rec.jitter_ns, int(rec.overrun),
                 rec.skipped)
            )  # fmt: skip
            if len(self._timing) >= tc.timing_batch:
                t, self._timing = self._timing, []
                pub.publish(
                    b"timing",
                    {
                        "first_index": t[0][0],
                        "latency_us": [x[1] / 1e3 for x in t],
                        "exec_us": [x[2] / 1e3 for x in t],
                        "jitter_us": [x[3] / 1e3 for x in t],
                        "overrun": [x[4] for x in t],
                        "skipped": [x[5] for x in t],
                        "drops": pub.drops,
                    },
                )
        if station.last is not None and k % tc.decimation == 0:
            pub.publish(b"plant", plant_message(station, k, tc.signals))

    def status(self) -> dict[str, Any]:
        """Messages sent and dropped (top-level keys of the ``status`` reply)."""
        pub = self.publisher
        return {
            "telemetry_sent": pub.sent if pub else 0,
            "telemetry_drops": pub.drops if pub else 0,
        }

    def describe(self) -> str:
        """Return the bound address."""
        return self.publisher.endpoint if self.publisher is not None else self._cfg.endpoint

    async def close(self) -> None:
        """Close the socket."""
        if self.publisher is not None:
            self.publisher.close()


def make(ctx: EndpointContext) -> TelemetryKind:
    """Registry factory of the ``telemetry`` kind."""
    return TelemetryKind(ctx)
