"""Linux timerfd with absolute CLOCK_MONOTONIC expiries, through ctypes.

Python 3.11 has no ``os.timerfd_create``.  A timerfd registered with ``loop.add_reader`` wakes
the event loop within tens of microseconds (docs/timing.md), where asyncio's own timers are
millisecond-grained.  :func:`open_timer` returns ``None`` where timerfd is unavailable (not
Linux, no libc), and the caller falls back to ``loop.call_at`` and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

CLOCK_MONOTONIC = 1
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = 0o4000
TFD_CLOEXEC = 0o2000000


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class TimerFd:
    """A one-shot timerfd armed at absolute monotonic times.

    :param libc: the loaded C library.
    :raises OSError: if ``timerfd_create`` fails.
    """

    def __init__(self, libc: ctypes.CDLL) -> None:
        """Create the timer (non-blocking, close-on-exec)."""
        self._settime = libc.timerfd_settime
        self._settime.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Itimerspec),
            ctypes.POINTER(_Itimerspec),
        ]
        create = libc.timerfd_create
        create.argtypes = [ctypes.c_int, ctypes.c_int]
        fd = create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd = fd
        self._spec = _Itimerspec()
        self._closed = False

    def arm_at(self, t_ns: int) -> None:
        """Fire once at absolute monotonic time ``t_ns`` (at once if it has passed)."""
        t_ns = max(t_ns, 1)  # an all-zero value would disarm the timer
        self._spec.it_value.tv_sec = t_ns // 1_000_000_000
        self._spec.it_value.tv_nsec = t_ns % 1_000_000_000
        if self._settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(self._spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def consume(self) -> int:
        """Read the expiration count (0 if the timer has not fired)."""
        try:
            return int.from_bytes(os.read(self.fd, 8), sys.byteorder)
        except BlockingIOError:
            return 0

    def close(self) -> None:
        """Close the descriptor (idempotent)."""
        if not self._closed:
            self._closed = True
            os.close(self.fd)


def open_timer() -> tuple[TimerFd | None, str]:
    """Return a timerfd, or ``None`` and the reason it is unavailable."""
    if not sys.platform.startswith("linux"):
        return None, f"timerfd needs Linux (this is {sys.platform})"
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        return TimerFd(libc), "timerfd (CLOCK_MONOTONIC, absolute expiry)"
    except (OSError, AttributeError) as err:
        return None, f"timerfd unavailable: {err}"
