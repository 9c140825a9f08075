"""Received CAN frames: which cycle takes them, and a frame with its payload replaced."""

from __future__ import annotations

import can

#: a receive timestamp this far ahead of the cycle is not a time to wait for (another clock)
_FUTURE_S = 1.0


def split_due(
    frames: list[can.Message], due_s: float | None
) -> tuple[list[can.Message], list[can.Message]]:
    """Split received frames into those of this cycle and those of a later one.

    A cycle that runs late to catch up (after the process was stalled) takes only the frames
    that had arrived by the next cycle's deadline, so that each frame reaches the cycle of the
    simulated time it arrived at and a stall does not look like a silent sender (a TCU command
    timeout) followed by a burst.  On time (``due_s`` ahead of every arrival) all are taken.
    Frames without a receive time, or stamped more than a second ahead, are taken at once.
    """
    if due_s is None:
        return frames, []
    now: list[can.Message] = []
    later: list[can.Message] = []
    for m in frames:
        ts = m.timestamp
        (later if due_s < ts <= due_s + _FUTURE_S else now).append(m)
    return now, later


def with_data(msg: can.Message, data: bytes) -> can.Message:
    """``msg`` with its payload replaced (a fault changed it), or ``msg`` itself."""
    if bytes(msg.data) == data:
        return msg
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, data=data, dlc=len(data),
        is_extended_id=msg.is_extended_id, channel=msg.channel,
    )  # fmt: skip
