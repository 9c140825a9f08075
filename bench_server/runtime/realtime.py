"""Real-time options of the process, each reporting whether it took effect.

Options: SCHED_FIFO priority, CPU affinity, ``mlockall``, timer slack
(``prctl(PR_SET_TIMERSLACK)``), ``/dev/cpu_dma_latency`` = 0 (the server's default; the others
are off by default), and a spin margin before each deadline.  Each returns an
:class:`OptionReport`; nothing fails silently.  The spin margin is only honoured under
SCHED_FIFO: under SCHED_OTHER a spinning process loses its wake-up
preemption and waits out whole scheduler ticks (docs/timing.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import resource
from dataclasses import dataclass, field

PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30
MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True, slots=True)
class OptionReport:
    """Outcome of one option: requested value, whether it took effect, and why."""

    requested: object
    effective: bool
    detail: str


#: how to turn the default dma-latency hold off
_DMA_OFF = "--no-dma-latency or runtime.realtime.cpu_dma_latency = false turns it off"


@dataclass(frozen=True, slots=True)
class RealtimeOptions:
    """Requested real-time settings.

    :param fifo_priority: SCHED_FIFO priority 1-99; 0 keeps SCHED_OTHER.
    :param cpus: CPUs to pin the process to; empty keeps the affinity.
    :param mlock: lock all pages (``mlockall(MCL_CURRENT | MCL_FUTURE)``).
    :param timer_slack_ns: timer slack to set; 0 keeps the default (50 us).
    :param cpu_dma_latency: hold ``/dev/cpu_dma_latency`` at 0 while running (the server's
        default: it keeps the CPUs out of deep C-states, whose exit latency would add to
        every wake-up).
    :param spin_margin_ns: wake this early and busy-wait to the deadline (FIFO only).
    """

    fifo_priority: int = 0
    cpus: tuple[int, ...] = ()
    mlock: bool = False
    timer_slack_ns: int = 0
    cpu_dma_latency: bool = False
    spin_margin_ns: int = 0


@dataclass
class AppliedRealtime:
    """What took effect; keeps resources (the dma-latency fd) open until :meth:`close`."""

    reports: dict[str, OptionReport] = field(default_factory=dict)
    spin_margin_ns: int = 0
    fifo: bool = False
    _dma_fd: int | None = None

    def as_dict(self) -> dict[str, dict[str, object]]:
        """JSON-able form of the reports."""
        return {
            k: {"requested": r.requested, "effective": r.effective, "detail": r.detail}
            for k, r in self.reports.items()
        }

    def close(self) -> None:
        """Release ``/dev/cpu_dma_latency`` (idempotent)."""
        if self._dma_fd is not None:
            os.close(self._dma_fd)
            self._dma_fd = None


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def apply(opts: RealtimeOptions) -> AppliedRealtime:
    """Apply ``opts`` to this process; report each option (never raises on permission)."""
    out = AppliedRealtime()
    r = out.reports
    if opts.fifo_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.fifo_priority))
            out.fifo = True
            r["sched_fifo"] = OptionReport(opts.fifo_priority, True, "SCHED_FIFO set")
        except PermissionError as err:
            why = f"needs root (CAP_SYS_NICE) or RLIMIT_RTPRIO >= {opts.fifo_priority}"
            r["sched_fifo"] = OptionReport(
                opts.fifo_priority, False, f"not permitted: {err.strerror}; {why}"
            )
        except (OSError, AttributeError) as err:
            r["sched_fifo"] = OptionReport(opts.fifo_priority, False, f"failed: {err}")
    else:
        r["sched_fifo"] = OptionReport(0, False, "off (SCHED_OTHER)")
    if opts.cpus:
        try:
            os.sched_setaffinity(0, set(opts.cpus))
            got = sorted(os.sched_getaffinity(0))
            r["cpu_affinity"] = OptionReport(list(opts.cpus), True, f"pinned to {got}")
        except OSError as err:
            detail = f"failed: {err}"
            if err.errno == errno.EINVAL:  # none of them online and allowed (left unchanged)
                allowed = sorted(os.sched_getaffinity(0))
                detail = (
                    f"failed: no CPU of {list(opts.cpus)} is available to this process "
                    f"(allowed: {allowed})"
                )
            r["cpu_affinity"] = OptionReport(list(opts.cpus), False, detail)
        except (ValueError, AttributeError) as err:  # a negative CPU number; not Linux
            r["cpu_affinity"] = OptionReport(list(opts.cpus), False, f"failed: {err}")
    else:
        r["cpu_affinity"] = OptionReport([], False, "off")
    if opts.mlock:
        rc = _libc().mlockall(MCL_CURRENT | MCL_FUTURE)
        code = ctypes.get_errno()
        detail = "all pages locked" if rc == 0 else f"failed: {os.strerror(code)}"
        if rc != 0 and code in (errno.EPERM, errno.ENOMEM):
            limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
            now = "unlimited" if limit == resource.RLIM_INFINITY else f"{limit // 1024} kB"
            detail += (
                f"; needs root (CAP_IPC_LOCK) or RLIMIT_MEMLOCK above the process size (now {now})"
            )
        r["mlock"] = OptionReport(True, rc == 0, detail)
    else:
        r["mlock"] = OptionReport(False, False, "off")
    if opts.timer_slack_ns:
        libc = _libc()
        want = opts.timer_slack_ns
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(want), 0, 0, 0) != 0:
            detail = f"failed: {os.strerror(ctypes.get_errno())}"
            r["timer_slack"] = OptionReport(want, False, detail)
        else:  # read back: the kernel keeps no slack at all for SCHED_FIFO tasks (6.x)
            got = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
            detail = f"{got} ns" if got == want else f"{got} ns in effect (requested {want} ns)"
            r["timer_slack"] = OptionReport(want, 0 <= got <= want, detail)
    else:
        r["timer_slack"] = OptionReport(0, False, "off (kernel default 50 us)")
    if opts.cpu_dma_latency:
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(fd, (0).to_bytes(4, "little"))
            out._dma_fd = fd
            r["cpu_dma_latency"] = OptionReport(
                True, True, f"held at 0 us (deep C-states off while running; {_DMA_OFF})"
            )
        except PermissionError as err:
            why = f"needs write access to /dev/cpu_dma_latency (root); {_DMA_OFF}"
            r["cpu_dma_latency"] = OptionReport(True, False, f"failed: {err.strerror}; {why}")
        except OSError as err:
            r["cpu_dma_latency"] = OptionReport(True, False, f"failed: {err.strerror}; {_DMA_OFF}")
    else:
        r["cpu_dma_latency"] = OptionReport(False, False, "off (--dma-latency holds it at 0)")
    if opts.spin_margin_ns:
        if out.fifo:
            out.spin_margin_ns = opts.spin_margin_ns
            r["spin_margin"] = OptionReport(opts.spin_margin_ns, True, "busy-wait before deadlines")
        else:
            r["spin_margin"] = OptionReport(
                opts.spin_margin_ns,
                False,
                "ignored: only safe under SCHED_FIFO (a spinning task can be preempted)",
            )
    else:
        r["spin_margin"] = OptionReport(0, False, "off")
    return out
