"""Exception hierarchy of bench-server.

Every exception the project raises on purpose derives from :class:`BenchError`, so a caller
can catch the project's own faults in one place.  Bad arguments to a function raise
:class:`ValueError`; the plant raises :class:`BenchValueError`, which is both.

Scenarios:

* :class:`ConfigError` -- a configuration file or a command-line override is malformed or
  physically impossible.  It carries the source (file or option), the dotted field path and
  the reason, and renders as one line ``source: field: reason``.  The CLI prints that line and
  exits with code 2.
* :class:`PlantDivergedError` -- the plant's state became non-finite; the server stops, the
  timing log is flushed, the exit code is 1.
"""

from __future__ import annotations


class BenchError(Exception):
    """Root of every exception raised deliberately by bench-server."""


class BenchValueError(BenchError, ValueError):
    """A value given to the project is wrong (an argument, a parameter, a request)."""


class ConfigError(BenchError):
    """A configuration value is malformed or physically impossible.

    :param source: the file path (or ``option --name``) the value came from.
    :param field: dotted path of the offending field, e.g. ``friction.k_pi_n_s_m``;
        empty when the whole file is at fault (unreadable, bad TOML syntax).
    :param reason: a human-readable explanation, including bounds where they apply.
    """

    def __init__(self, source: str, field: str, reason: str) -> None:
        self.source = source
        self.field = field
        self.reason = reason
        super().__init__(self.line())

    def line(self) -> str:
        """Return the one-line rendering ``source: field: reason``."""
        if self.field:
            return f"{self.source}: {self.field}: {self.reason}"
        return f"{self.source}: {self.reason}"


class PlantDivergedError(BenchError):
    """The plant's state is no longer finite (a numerical blow-up)."""
