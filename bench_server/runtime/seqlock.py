"""A seqlock over shared memory: one writer process, readers that never block it.

The block is ``[seq, index, v0, v1, ...]`` (8 bytes each).  The writer makes ``seq`` odd,
writes the index and the values, then makes ``seq`` even again; a reader copies the block
and accepts the copy only if ``seq`` was even and unchanged around it, else it tries again.
So a reader always gets one write's values whole (one cycle's snapshot, never torn) and the
writer never waits for a reader.  The order of the stores is the program order on x86-64
(total store order); on weaker memory models the copy could still be retried forever only
if the writer never paused, which a 1 kHz writer does.
"""

from __future__ import annotations

import os
import time
from multiprocessing import shared_memory
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray


class TornReadError(RuntimeError):
    """No consistent copy within the retries (the writer never paused)."""


class Seqlock:
    """A seqlock block of ``size`` float64 values in shared memory.

    :param size: values per snapshot.
    :param name: attach to this existing block (a reader); ``None`` creates one (the writer).

    :param track: leave an attached block registered with this process' resource tracker;
        True only where the tracker is the writer's (a ``multiprocessing`` child), since a
        tracker of its own would remove the writer's block when this process ends (bpo-39959).
    """

    def __init__(self, size: int, name: str | None = None, track: bool = True) -> None:
        """Create or attach the block."""
        nbytes = 8 * (size + 2)
        self.owner = name is None
        self._shm = shared_memory.SharedMemory(name=name, create=self.owner, size=nbytes)
        if not self.owner and not track:
            from multiprocessing import resource_tracker

            resource_tracker.unregister(self._shm._name, "shared_memory")  # type: ignore[attr-defined]
        self.size = size
        self._seq: NDArray[np.uint64] = np.ndarray((2,), dtype=np.uint64, buffer=self._shm.buf)
        self._vals: NDArray[np.float64] = np.ndarray(
            (size,), dtype=np.float64, buffer=self._shm.buf, offset=16
        )
        self._copy = np.empty(size, dtype=np.float64)
        if self.owner:
            self._seq[:] = 0
        self.retries = 0

    @property
    def name(self) -> str:
        """The block's name (a reader attaches with it)."""
        return self._shm.name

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
        """Detach; the writer also removes the block (idempotent)."""
        shm, self._shm = self._shm, None  # type: ignore[assignment]
        if shm is None:
            return
        del self._seq, self._vals
        shm.close()
        if self.owner:
            shm.unlink()
