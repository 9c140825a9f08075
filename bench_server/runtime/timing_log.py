"""Per-cycle timing log: preallocated buffers, a background writer, a compact binary file.

File layout (little-endian)::

    offset  size  field
    0       8     magic  b"BSTIMLOG"
    8       4     version (uint32) = 1
    12      4     record size in bytes (uint32) = 45
    16      8     period_ns (uint64)
    24      8     t0_ns (int64, CLOCK_MONOTONIC at the start of the grid)
    32      8     t0_unix_ns (int64, wall clock at the same instant)
    40      24    reserved (zero)
    64      ...   records, packed, one per executed cycle:

    index u64 | deadline_ns i64 (since t0) | latency_ns i64 (wake - deadline) |
    exec_ns i64 (work time) | jitter_ns i64 (wake-to-wake minus its nominal span) |
    overrun u8 (work not done by the next deadline) | skipped u32 (cycles skipped before it)

The cycle only writes into a preallocated numpy buffer; full buffers go to a writer thread
through a queue and come back empty, so the cycle never waits on the disk.  ``close()``
writes the partial buffer, joins the writer and fsyncs: nothing recorded is lost on shutdown.

The writer thread also keeps bounded statistics (:mod:`.timing_stats`), so
:meth:`TimingLog.summary` needs no records in memory, and rotates the file (:class:`Rotation`),
logrotate-style: when ``timing.bstl`` is full it becomes ``timing.bstl.1``, the former ``.1``
becomes ``.2`` and so on; beyond ``keep`` rotated files the oldest is deleted.  Each file is a
complete log with the same header (t0 stays the grid's, record indexes continue), so
:func:`read_log` reads any one alone and :func:`read_logs` reads them all in order.  A file
closed by rotation gets its own ``<file>.summary.json`` (renamed along with it).
"""

from __future__ import annotations

import os
import queue
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.runtime.timing_files import rotated_files, shift, summary_path
from bench_server.runtime.timing_stats import StreamStats

if TYPE_CHECKING:
    from numpy.typing import NDArray

MAGIC = b"BSTIMLOG"
VERSION = 1
HEADER = struct.Struct("<8sIIQqq24x")
RECORD = np.dtype(
    [
        ("index", "<u8"),
        ("deadline_ns", "<i8"),
        ("latency_ns", "<i8"),
        ("exec_ns", "<i8"),
        ("jitter_ns", "<i8"),
        ("overrun", "u1"),
        ("skipped", "<u4"),
    ],
    align=False,
)
assert RECORD.itemsize == 45
assert HEADER.size == 64


@dataclass(frozen=True, slots=True)
class LogHeader:
    """Header of a timing log."""

    period_ns: int
    t0_ns: int
    t0_unix_ns: int


@dataclass(frozen=True, slots=True)
class Rotation:
    """When the writer starts a new file, and how many old ones it keeps.

    :param max_bytes: rotate before a file would exceed this size (header included);
        ``None``: no size limit.
    :param max_s: rotate when a record's deadline is this long after the file's first one;
        ``None``: no time limit.
    :param keep: rotated files kept (``.1`` newest ... ``.keep`` oldest); 0: none.
    """

    max_bytes: int | None = 64 * 1024 * 1024
    max_s: float | None = None
    keep: int = 8

    def __post_init__(self) -> None:
        """Refuse a limit no file can meet."""
        if self.max_bytes is not None and self.max_bytes < HEADER.size + RECORD.itemsize:
            raise BenchValueError(f"max_bytes {self.max_bytes} is below one record")
        if self.max_s is not None and not self.max_s > 0.0:
            raise BenchValueError(f"max_s must be positive, got {self.max_s}")
        if self.keep < 0:
            raise BenchValueError(f"keep must be >= 0, got {self.keep}")


class TimingLog:
    """Collects cycle records and writes them in the background.

    :param path: output file (created or truncated, and rotated files of an earlier run of
        the same name deleted); ``None`` keeps no file.
    :param period_ns: cycle period, written to the header.
    :param t0_ns: start of the deadline grid (monotonic).
    :param t0_unix_ns: wall-clock time at ``t0_ns``.
    :param buffer_records: records per buffer.
    :param buffers: preallocated buffers in the pool.
    :param keep: also keep all records in memory, for :meth:`records` (benchmarks, tests);
        :meth:`summary` does not need them.
    :param rotation: when to start a new file; ``None``: one file, unbounded.
    """

    def __init__(
        self,
        path: str | Path | None,
        period_ns: int,
        t0_ns: int,
        t0_unix_ns: int,
        buffer_records: int = 4096,
        buffers: int = 8,
        keep: bool = False,
        rotation: Rotation | None = None,
    ) -> None:
        """Open the file, write the header, start the writer thread."""
        self.header = LogHeader(period_ns, t0_ns, t0_unix_ns)
        self._free: queue.SimpleQueue[NDArray[Any]] = queue.SimpleQueue()
        for _ in range(buffers):
            self._free.put(np.zeros(buffer_records, dtype=RECORD))
        self._full: queue.SimpleQueue[NDArray[Any] | None] = queue.SimpleQueue()
        self._n = buffer_records
        self._buf = self._free.get()
        self._i = 0
        self.count = 0
        self.extra_buffers = 0
        self.rotations = 0
        self._kept: list[NDArray[Any]] = []
        self._keep = keep
        self._rotation = rotation
        self._lock = threading.Lock()
        self._stats = StreamStats(period_ns)
        self._file_stats = StreamStats(period_ns)
        self._path = None if path is None else Path(path)
        self._file: BinaryIO | None = None
        if self._path is not None:
            for old in rotated_files(self._path):  # a former run's: not part of this one
                old.unlink(missing_ok=True)
                summary_path(old).unlink(missing_ok=True)
            self._open()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._writer, name="timing-log", daemon=True)
        self._thread.start()
        self._closed = False

    def _open(self) -> None:
        assert self._path is not None
        self._file = f = self._path.open("wb")  # closed in close() or _rotate()
        h = self.header
        f.write(HEADER.pack(MAGIC, VERSION, RECORD.itemsize, h.period_ns, h.t0_ns, h.t0_unix_ns))
        self._file_stats = StreamStats(h.period_ns)

    def append(
        self,
        index: int,
        deadline_ns: int,
        latency_ns: int,
        exec_ns: int,
        jitter_ns: int,
        overrun: bool,
        skipped: int,
    ) -> None:
        """Store one cycle's record (never blocks)."""
        rec = self._buf[self._i]
        rec["index"] = index
        rec["deadline_ns"] = deadline_ns
        rec["latency_ns"] = latency_ns
        rec["exec_ns"] = exec_ns
        rec["jitter_ns"] = jitter_ns
        rec["overrun"] = overrun
        rec["skipped"] = skipped
        self._i += 1
        self.count += 1
        if self._i == self._n:
            self._full.put(self._buf)
            try:
                self._buf = self._free.get_nowait()
            except queue.Empty:
                self._buf = np.zeros(self._n, dtype=RECORD)
                self.extra_buffers += 1
            self._i = 0

    def _writer(self) -> None:
        while True:
            buf = self._full.get()
            if buf is None:
                return
            try:
                with self._lock:
                    self._stats.add(buf)
                if self._file is not None:
                    self._write(buf)
                if self._keep:
                    self._kept.append(buf.copy())
            except BaseException as err:  # the cycle must learn of it, not die of it
                self.error = err
            self._free.put(buf)

    def _room(self, recs: NDArray[Any]) -> int:
        """Return how many of ``recs`` still go into the current file."""
        rot, fs = self._rotation, self._file_stats
        if rot is None:
            return int(recs.size)
        room = int(recs.size)
        if rot.max_bytes is not None:
            room = min(room, (rot.max_bytes - HEADER.size) // RECORD.itemsize - fs.cycles)
        if rot.max_s is not None:
            first = int(recs["deadline_ns"][0]) if fs.cycles == 0 else fs.first_deadline_ns
            end = first + round(rot.max_s * 1e9)
            room = min(room, int(np.searchsorted(recs["deadline_ns"], end, side="left")))
        return room

    def _write(self, recs: NDArray[Any]) -> None:
        """Write ``recs`` to the file, rotating where a file is full."""
        assert self._file is not None
        while recs.size:
            n = self._room(recs)
            if n <= 0:
                self._rotate()
                continue
            self._file.write(recs[:n].tobytes())
            self._file_stats.add(recs[:n])
            recs = recs[n:]

    def _rotate(self) -> None:
        """Close the full file, shift the rotated ones, delete the oldest, open a new one."""
        assert self._file is not None
        assert self._path is not None
        assert self._rotation is not None
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        summ = self._file_stats.summary()
        summ["first_index"] = self._file_stats.first_index
        summ["last_index"] = self._file_stats.last_index
        shift(self._path, self._rotation.keep, summ)
        self.rotations += 1
        self._open()

    def records(self) -> NDArray[Any]:
        """All records so far (complete after :meth:`close`).

        :raises RuntimeError: if the log was made without ``keep``.
        """
        if not self._keep:
            raise RuntimeError("TimingLog.records() needs keep=True; use summary()")
        parts = [*self._kept]
        if not self._closed and self._i:
            parts.append(self._buf[: self._i].copy())
        return np.concatenate(parts) if parts else np.zeros(0, dtype=RECORD)

    def summary(self) -> dict[str, Any]:
        """Statistics of the records so far, as :func:`summary` gives.

        Before :meth:`close`: those the writer has taken plus the partial buffer (a full one
        still in the queue is not counted yet); after it, all of them.

        Percentiles come from the writer's histograms (within 0.5 µs, see
        :mod:`.timing_stats`), so no records need to be kept.
        """
        with self._lock:
            if self._closed or not self._i:
                return self._stats.summary()
            stats = self._stats.copy()
        stats.add(self._buf[: self._i].copy())
        return stats.summary()

    def close(self) -> None:
        """Write what is left, stop the writer, flush and fsync (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._i:
            self._full.put(self._buf[: self._i].copy())
        self._full.put(None)
        self._thread.join()
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def read_log(path: str | Path) -> tuple[LogHeader, NDArray[Any]]:
    """Read a timing log written by :class:`TimingLog`.

    :raises ValueError: if the file is not a timing log or is truncated mid-header.
    """
    data = Path(path).read_bytes()
    if len(data) < HEADER.size:
        raise BenchValueError(f"{path}: too short for a timing log ({len(data)} bytes)")
    magic, version, rec_size, period, t0, t0_unix = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BenchValueError(f"{path}: not a bench-server timing log (magic {magic!r})")
    if version != VERSION or rec_size != RECORD.itemsize:
        raise BenchValueError(f"{path}: unsupported version {version} / record size {rec_size}")
    body = data[HEADER.size :]
    n = len(body) // RECORD.itemsize  # a torn last record (crash mid-write) is dropped
    recs = np.frombuffer(body[: n * RECORD.itemsize], dtype=RECORD)
    return LogHeader(period, t0, t0_unix), recs


def percentiles_us(values_ns: NDArray[Any]) -> dict[str, float | None]:
    """p50/p90/p99/p99.9/max of nanosecond values, in microseconds."""
    if values_ns.size == 0:
        return {"p50_us": None, "p90_us": None, "p99_us": None, "p999_us": None, "max_us": None}
    v = values_ns.astype(np.float64) / 1e3
    q = np.percentile(v, [50.0, 90.0, 99.0, 99.9])
    return {
        "p50_us": float(q[0]),
        "p90_us": float(q[1]),
        "p99_us": float(q[2]),
        "p999_us": float(q[3]),
        "max_us": float(v.max()),
    }


def summary(header: LogHeader, recs: NDArray[Any]) -> dict[str, Any]:
    """Statistics of a run: latency, jitter, execution time; overruns and skips."""
    return {
        "cycles": int(recs.size),
        "period_us": header.period_ns / 1e3,
        "duration_s": float(recs["deadline_ns"][-1] / 1e9) if recs.size else 0.0,
        "latency": percentiles_us(recs["latency_ns"]),
        "jitter": percentiles_us(np.abs(recs["jitter_ns"][1:])),
        "exec": percentiles_us(recs["exec_ns"]),
        "overruns": int(np.count_nonzero(recs["overrun"])),
        "skipped": int(recs["skipped"].sum()),
        "late_over_1_period": int(np.count_nonzero(recs["latency_ns"] > header.period_ns)),
    }


def read_logs(path: str | Path) -> tuple[LogHeader, NDArray[Any]]:
    """Read a timing log and its rotated files (that still exist), oldest first, as one.

    :raises ValueError: if a file is not a timing log, or belongs to another run (header).
    """
    header, recs = read_log(path)
    parts = []
    for p in rotated_files(path):
        h, r = read_log(p)
        if h != header:
            raise BenchValueError(f"{p}: not of the same run as {path} (header {h})")
        parts.append(r)
    return header, np.concatenate([*parts, recs]) if parts else recs
