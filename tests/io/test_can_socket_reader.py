"""The CAN endpoint's reader on a bus with a file descriptor (socketcan): every waiting frame.

python-can's notifier on an event loop reads one frame per loop pass; when the cycle runs
late (a TCG guest: ~25 ms a cycle) that is one frame per cycle, the socket overflowed, the
kernel dropped the newer frames, and of each EOL_Cmd_A/B pair sent back to back the second
was the one dropped: the command went stale and the TCU timed out to zero pressure.
"""

from __future__ import annotations

import asyncio
import socket
import uuid

import can

from bench_server.io.can_endpoint import CanEndpoint


class SocketLikeBus(can.BusABC):
    """Frames waiting in a 'socket': its fd is readable while any are left."""

    def __init__(self, frames: list[can.Message], fail_after: int | None = None) -> None:
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self.waiting = list(frames)
        self.fail_after = fail_after
        self.recvs = 0
        self.channel_info = "socket-like"
        if self.waiting:
            self._w.send(b"x")

    def fileno(self) -> int:
        return self._r.fileno()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        assert timeout == 0  # never blocks the event loop
        self.recvs += 1
        if self.fail_after is not None and self.recvs > self.fail_after:
            raise can.CanOperationError("Network is down")
        if not self.waiting:
            return None
        msg = self.waiting.pop(0)
        if not self.waiting:
            self._r.recv(16)  # drained: the fd is no longer readable
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def shutdown(self) -> None:
        self._r.close()
        self._w.close()
        super().shutdown()


def frames(n: int) -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x201 + k % 2, data=bytes(8), is_extended_id=False)
        for k in range(n)
    ]


def endpoint_on(bus: SocketLikeBus) -> CanEndpoint:
    ep = CanEndpoint("virtual", f"unused-{uuid.uuid4().hex}")
    ep.bus.shutdown()
    ep.bus = bus
    return ep


async def _loop_passes(ep: CanEndpoint, passes: int) -> None:
    ep.start(asyncio.get_running_loop())
    for _ in range(passes):
        await asyncio.sleep(0)


def test_one_readiness_takes_every_waiting_frame() -> None:
    bus = SocketLikeBus(frames(200))
    ep = endpoint_on(bus)
    try:
        asyncio.run(_loop_passes(ep, 2))
        assert [m.arbitration_id for m in ep.drain()] == [0x201, 0x202] * 100  # in order
        assert ep.counters.rx == 200
        assert ep._notifier is None  # no reader thread, no one-frame-per-pass reader
    finally:
        ep.close()


def test_a_dead_socket_is_recorded_and_no_longer_read() -> None:
    bus = SocketLikeBus(frames(5), fail_after=3)
    ep = endpoint_on(bus)
    try:
        asyncio.run(_loop_passes(ep, 3))
        assert ep.counters.rx == 3
        assert ep.failure == "CAN receive failed: CanOperationError: Network is down"
        assert bus.recvs == 4  # removed from the loop after the failure
    finally:
        ep.close()
