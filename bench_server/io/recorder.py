"""Recording of a run: plant signals to MF4 (asammdf), CAN traffic to BLF and ASC (python-can).

The cycle only copies values into preallocated buffers (:meth:`Recorder.sample`,
:meth:`Recorder.frame`); a writer thread appends full buffers to the MDF and feeds python-can's
writers, so file I/O and compression never run in the cycle.  :meth:`Recorder.close` (on
SIGTERM, ``stop``, ``--duration`` or a failure) drains what is left and writes complete files:
``plant.mf4``, ``can.blf``, ``can.asc``.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from asammdf import MDF, Signal

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

CHUNK = 1000


class Recorder:
    """Writes one run's recording into ``out_dir``.

    :param out_dir: created if missing.
    :param channels: ``(name, unit)`` of each recorded plant value, in :meth:`sample` order.
    :param can_log: also write the CAN traffic (BLF and ASC).
    """

    def __init__(
        self, out_dir: str | Path, channels: Sequence[tuple[str, str]], can_log: bool = True
    ) -> None:
        """Open the files; start the writer thread."""
        logging.getLogger("asammdf").setLevel(logging.ERROR)
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.channels = list(channels)
        self._t = np.empty(CHUNK)
        self._v = np.empty((CHUNK, len(self.channels)))
        self._n = 0
        self.samples = 0
        self.frames = 0
        self.error: str | None = None
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._mdf = MDF(version="4.10")
        self._group: int | None = None
        self._writers: list[can.Listener] = []
        if can_log:
            self._writers = [
                can.BLFWriter(self.dir / "can.blf"),
                can.ASCWriter(self.dir / "can.asc"),
            ]
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # -- cycle side --------------------------------------------------------------------
    def sample(self, t_s: float, values: Sequence[float]) -> None:
        """Record one row of plant values at simulated time ``t_s``."""
        i = self._n
        self._t[i] = t_s
        self._v[i] = values
        self._n = i + 1
        if self._n == CHUNK:
            self._q.put((self._t, self._v))
            self._t, self._v = np.empty(CHUNK), np.empty((CHUNK, len(self.channels)))
            self._n = 0

    def frame(self, msg: can.Message) -> None:
        """Record one CAN frame (received or sent; its timestamp is kept)."""
        self.frames += 1
        self._q.put(msg)

    # -- writer thread ------------------------------------------------------------------
    def _append(self, t: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        if t.size == 0:
            return
        if self._group is None:
            sigs = [
                Signal(v[:, k].copy(), t.copy(), name=name, unit=unit)
                for k, (name, unit) in enumerate(self.channels)
            ]
            self._mdf.append(sigs, comment="bench-server plant signals", common_timebase=True)
            self._group = len(self._mdf.groups) - 1
        else:
            self._mdf.extend(
                self._group,
                [(t.copy(), None)] + [(v[:, k].copy(), None) for k in range(v.shape[1])],
            )
        self.samples += t.size

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                if isinstance(item, can.Message):
                    for w in self._writers:
                        w.on_message_received(item)
                else:
                    self._append(*item)
            except Exception as err:
                self.error = self.error or f"{type(err).__name__}: {err}"

    def close(self) -> None:
        """Drain, write and close every file (idempotent)."""
        if not self._thread.is_alive():
            return
        self._q.put((self._t[: self._n].copy(), self._v[: self._n].copy()))
        self._n = 0
        self._q.put(None)
        self._thread.join()
        for w in self._writers:
            w.stop()
        try:
            if self._group is None:  # nothing sampled: an empty but valid file
                self._mdf.append([Signal(np.empty(0), np.empty(0), name=n, unit=u)
                                  for n, u in self.channels], common_timebase=True)  # fmt: skip
            self._mdf.save(self.dir / "plant.mf4", overwrite=True)
        except Exception as err:
            self.error = self.error or f"{type(err).__name__}: {err}"
        finally:
            self._mdf.close()

    def status(self) -> dict[str, Any]:
        """Counters for ``status`` and the summary."""
        return {"dir": str(self.dir), "samples": self.samples + self._n, "frames": self.frames,
                "error": self.error}  # fmt: skip
