"""A seqlock over shared memory: one writer process, readers that never block it.

The block is ``[seq, index, v0, v1, ...]`` (8 bytes each).  The writer makes ``seq`` odd,
writes the index and the values, then makes ``seq`` even again; a reader copies the block
and accepts the copy only if ``seq`` was even and unchanged around it, else it tries again.
So a reader always gets one write's values whole (one cycle's snapshot, never torn) and the
writer never waits for a reader.  It relies on the stores and loads being seen in program
order, which x86-64 guarantees (total store order) and the bench is built and tested on; a
weaker memory model (ARM) would need barriers that numpy does not give.
"""

from __future__ import annotations

import mmap
import os
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray


class TornReadError(RuntimeError):
    """No consistent copy within the retries (the writer never paused)."""


class Seqlock:
    """A seqlock block of ``size`` float64 values in shared memory.

    The memory is a ``memfd`` (no name in ``/dev/shm``, which a minimal guest may lack, and
    nothing left behind when a process is killed); a reader maps the writer's file
    descriptor, passed to it at its start (``subprocess.Popen(pass_fds=...)``).

    :param size: values per snapshot.
    :param fd: map this block (a reader's end); ``None`` creates one (the writer).
    """

    def __init__(self, size: int, fd: int | None = None) -> None:
        """Create or map the block."""
        nbytes = 8 * (size + 2)
        self.owner = fd is None
        if fd is None:
            fd = os.memfd_create("bench-image", 0)
            os.ftruncate(fd, nbytes)
        self.fd = fd
        self._map = mmap.mmap(fd, nbytes)
        self.size = size
        self._seq: NDArray[np.uint64] = np.ndarray((2,), dtype=np.uint64, buffer=self._map)
        self._vals: NDArray[np.float64] = np.ndarray(
            (size,), dtype=np.float64, buffer=self._map, offset=16
        )
        self._copy = np.empty(size, dtype=np.float64)
        if self.owner:
            self._seq[:] = 0
        self.retries = 0

    def write(self, index: int, values: Sequence[float] | NDArray[np.float64]) -> None:
        """Writer: publish one snapshot (never waits)."""
        seq = self._seq
        seq[0] += 1  # odd: a write is in progress
        seq[1] = index
        self._vals[:] = values
        seq[0] += 1  # even: done

    def read(self, timeout_s: float = 0.5) -> tuple[int, NDArray[np.float64]]:
        """Reader: the index and a copy of the values of one whole snapshot.

        A write in progress (the writer was preempted in the middle of it) is waited for,
        yielding the CPU between tries, for at most ``timeout_s``.

        :raises TornReadError: no consistent copy within ``timeout_s``.
        """
        seq, vals, out = self._seq, self._vals, self._copy
        end = 0
        tries = 0
        while True:
            s1 = int(seq[0])
            if not s1 & 1:
                index = int(seq[1])
                np.copyto(out, vals)
                if int(seq[0]) == s1:
                    return index, out.copy()
            self.retries += 1
            tries += 1
            if tries % 64 == 0:
                now = time.monotonic_ns()
                if end == 0:
                    end = now + round(timeout_s * 1e9)
                elif now > end:
                    raise TornReadError(f"no consistent snapshot within {timeout_s} s")
                os.sched_yield()

    @property
    def written(self) -> int:
        """Snapshots written so far (by anyone; 0 before the first)."""
        return int(self._seq[0]) // 2

    def close(self) -> None:
        """Unmap the block and close its file descriptor (idempotent)."""
        m, self._map = self._map, None  # type: ignore[assignment]
        if m is None:
            return
        del self._seq, self._vals
        m.close()
        os.close(self.fd)
