"""The ``events`` endpoint kind: the station's audit trail into JSON-Lines event logs.

After every cycle the entries of :attr:`Station.audit <bench_server.station.Station.audit>`
(every command the bench took, every event it raised, what other endpoints added) move to
``<timing_log>.events.jsonl`` (beside the timing log) and ``<record_dir>/events.jsonl``, one
JSON object a line::

    {"kind": "header", "version": 1, "cycle_s": 0.001, "t0_unix_ns": 1766068541000000000}
    {"t_s": 1.25, "kind": "write", "source": "modbus", "tag": "heartbeat", "value": 7}

``t_s`` is the station's simulated time; ``t0_unix_ns`` the wall-clock time of ``t_s = 0``
(from the first cycle's deadline; null without a clock).  A field called ``t_s`` or ``kind``
is written as ``t_s_`` / ``kind_``.  The files are buffered, flushed once a second of cycle
time and flushed and fsynced on close; a cycle in which nothing happened costs one test.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from bench_server.core.errors import ConfigError
from bench_server.io.endpoint import Endpoint

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station

VERSION = 1
SUFFIX = ".events.jsonl"
FLUSH_S = 1.0
_RESERVED = ("t_s", "kind")


def event_paths(timing_log: str | None, record_dir: str | None) -> list[Path]:
    """Return where the event log goes: beside the timing log, into the recording folder."""
    paths = [Path(f"{timing_log}{SUFFIX}")] if timing_log is not None else []
    if record_dir is not None:
        paths.append(Path(record_dir) / "events.jsonl")
    return list(dict.fromkeys(paths))


def line(t_s: float, kind: str, fields: dict[str, Any]) -> str:
    """Return one entry as its JSON line (without the newline)."""
    if any(k in fields for k in _RESERVED):
        fields = {f"{k}_" if k in _RESERVED else k: v for k, v in fields.items()}
    return json.dumps({"t_s": round(t_s, 9), "kind": kind, **fields}, default=str)


class EventLog:
    """Buffered JSON-Lines files that get the same lines.

    :raises OSError: if a file cannot be created.
    """

    def __init__(self, paths: Iterable[Path]) -> None:
        """Create (truncate) the files."""
        self.paths = list(paths)
        self.lines = 0
        self.error: str | None = None
        self._files: list[IO[str]] = []
        try:
            for p in self.paths:
                self._files.append(p.open("w", encoding="utf-8", buffering=1 << 20))
        except OSError:
            self.close()
            raise

    def write(self, text: str, n: int) -> None:
        """Append ``n`` lines (``text`` ends with a newline); a failing disk stops the log."""
        if self.error is not None:
            return
        try:
            for f in self._files:
                f.write(text)
            self.lines += n
        except OSError as err:
            self._fail(err)

    def flush(self, sync: bool = False) -> None:
        """Hand the buffers to the OS (and with ``sync`` to the disk)."""
        if self.error is not None:
            return
        try:
            for f in self._files:
                f.flush()
                if sync:
                    os.fsync(f.fileno())
        except OSError as err:
            self._fail(err)

    def _fail(self, err: OSError) -> None:
        self.error = f"{err.filename or ', '.join(map(str, self.paths))}: {err.strerror}"
        print(f"bench-server: event log stopped: {self.error}", file=sys.stderr)

    def close(self) -> None:
        """Flush, fsync and close every file (idempotent)."""
        self.flush(sync=True)
        for f in self._files:
            try:
                f.close()
            except OSError as err:  # the last flush failed again: already reported
                self.error = self.error or str(err)
        self._files = []


class EventsKind(Endpoint):
    """The ``events`` endpoint kind: moves the audit trail into the event log each cycle."""

    name = "events"
    status_path = ("events",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep where the files go; they open in :meth:`open`."""
        log = ctx.timing_log  # the run's, not the configuration's: run_server may have none
        self._field = "runtime.timing_log" if log is not None else "record.dir"
        self.paths = event_paths(log, ctx.cfg.record.dir)
        self._due: Callable[[], float | None] = ctx.due
        self._cycle_s = ctx.station.params.cycle_s
        self._station = ctx.station
        self.log: EventLog | None = None
        self._header = False
        self._next_flush = FLUSH_S

    async def open(self) -> None:
        """Create the files."""
        try:
            self.log = EventLog(self.paths)
        except OSError as err:
            raise ConfigError(
                "configuration", self._field, f"cannot write {err.filename}: {err.strerror}"
            ) from err

    def emit(self, station: Station, k: int) -> None:
        """Move the cycle's entries to the files; flush once a second of cycle time."""
        if not self._header:
            self._write_header(station)
        if station.audit:
            self._move(station)
        if station.t_s >= self._next_flush and self.log is not None:
            self._next_flush = station.t_s + FLUSH_S
            self.log.flush()

    def _write_header(self, station: Station) -> None:
        self._header = True
        due = self._due()  # the next deadline: where the station's time is now
        t0 = None if due is None else round(due * 1e9 - station.t_s * 1e9)
        head = {"kind": "header", "version": VERSION, "cycle_s": self._cycle_s, "t0_unix_ns": t0}
        if self.log is not None:
            self.log.write(json.dumps(head) + "\n", 1)

    def _move(self, station: Station) -> None:
        audit = station.audit
        out = []
        while audit:
            out.append(line(*audit.popleft()))
        if self.log is not None:
            self.log.write("\n".join(out) + "\n", len(out))

    def status(self) -> dict[str, Any] | None:
        """Lines written, the files, the error that stopped the log (None: none)."""
        if self.log is None:
            return None
        files = [str(p) for p in self.paths]
        return {"files": files, "lines": self.log.lines, "error": self.log.error}

    def describe(self) -> str:
        """Where."""
        return ", ".join(str(p) for p in self.paths)

    async def close(self) -> None:
        """Take what is left, flush and fsync."""
        if self.log is None:
            return
        if not self._header:
            self._write_header(self._station)
        if self._station.audit:
            self._move(self._station)
        self.log.close()


def make(ctx: EndpointContext) -> EventsKind:
    """Registry factory of the ``events`` kind."""
    return EventsKind(ctx)
