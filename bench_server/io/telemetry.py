"""ZeroMQ PUB telemetry that never blocks the cycle.

Messages are two frames, ``[topic, JSON]``; subscribe to ``b"timing"``, ``b"plant"`` or ``b""``.
The socket sets ``SNDHWM`` and ``XPUB_NODROP`` so that a full queue shows up as ``EAGAIN`` on
the non-blocking send instead of a silent drop: every message that does not go out is
counted in :attr:`Publisher.drops`.  A slow or absent subscriber therefore costs the cycle
one failed ``send`` call, nothing more.
"""

from __future__ import annotations

import json
from typing import Any

import zmq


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
