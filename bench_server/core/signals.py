"""The signal catalog: every signal and command of the station, declared once.

A :class:`Signal` has a name, a unit, a kind (``bool``, ``int``, ``float``, ``enum``), a range,
whether it may be written and its owner (``plc``, ``plant``, ``tcu``, ``tcu.command``).  The
catalog is built once at start-up (:func:`bench_server.config.station.build_catalog`) from the
PLC's commands and values, the plant's measured values, the TCU's CAN values and the tag map's
ranges.  Everything that names a signal -- the tag map, the CAN mapping, ``set_param``,
telemetry, recording, status -- resolves its names here once, so that a name is checked in one
place and a write is refused the same way by every path.

Names are unique within an owner; the same name may stand for different things under two
owners (``pressure_bar.K81`` is a measured pressure of the plant and a pressure command of the
TCU), so every lookup names the owners it searches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from collections.abc import Iterable


class InvalidValueError(BenchValueError):
    """A value for a signal is of the wrong kind or outside the signal's range."""


class UnknownSignalError(BenchValueError):
    """A name is not in the catalog (under the owners searched)."""


@dataclass(frozen=True, slots=True)
class Signal:
    """One named signal or command.

    :param minimum: smallest value a write may set (``None``: unbounded), inclusive.
    :param maximum: largest value a write may set (``None``: unbounded), inclusive.
    :param choices: the allowed values of an ``enum`` signal.
    """

    name: str
    owner: str
    kind: str = "float"
    unit: str = ""
    writable: bool = False
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    description: str = ""

    def range_text(self) -> str:
        """Return the allowed values for a reader: ``[0, 16] bar``, ``true or false``."""
        if self.kind == "bool":
            return "true or false"
        if self.kind == "enum":
            return " | ".join(self.choices)
        lo = "-inf" if self.minimum is None else f"{self.minimum:g}"
        hi = "inf" if self.maximum is None else f"{self.maximum:g}"
        what = "an integer" if self.kind == "int" else "a number"
        return f"{what} in [{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")

    def check(self, value: object, label: str | None = None) -> float | bool | str:
        """Return ``value`` as this signal's kind, or refuse it.

        :param label: the name the caller used (an alias), for the message.
        :raises InvalidValueError: naming the signal and its range.
        """
        name = label or self.name
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise InvalidValueError(f"{name} needs true or false, got {value!r}")
            return value
        if self.kind == "enum":
            if not isinstance(value, str):
                raise InvalidValueError(f"{name} needs one of {self.range_text()}, got {value!r}")
            if value not in self.choices:
                raise InvalidValueError(f"unknown {name} {value!r}; one of: {self.range_text()}")
            return value
        numeric = isinstance(value, int | float) and not isinstance(value, bool)
        if not numeric or not math.isfinite(float(value)):  # type: ignore[arg-type]
            raise InvalidValueError(
                f"{name} needs a finite number ({self.range_text()}), got {value!r}"
            )
        v = float(value)  # type: ignore[arg-type]
        if self.kind == "int" and v != int(v):
            raise InvalidValueError(f"{name} needs {self.range_text()}, got {value!r}")
        lo, hi = self.minimum, self.maximum
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise InvalidValueError(f"{name} needs {self.range_text()}, got {value!r}")
        return v


@dataclass(frozen=True)
class Catalog:
    """All signals, looked up by ``(owner, name)``."""

    signals: tuple[Signal, ...]
    _by_key: dict[tuple[str, str], int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Index the signals; refuse a name declared twice under one owner."""
        by_key: dict[tuple[str, str], int] = {}
        for i, s in enumerate(self.signals):
            key = (s.owner, s.name)
            if key in by_key:
                raise BenchValueError(f"signal {s.owner}.{s.name} declared twice")
            by_key[key] = i
        object.__setattr__(self, "_by_key", by_key)

    def find(self, name: str, owners: Iterable[str]) -> Signal | None:
        """Return the first signal called ``name`` under ``owners`` (in their order)."""
        for owner in owners:
            i = self._by_key.get((owner, name))
            if i is not None:
                return self.signals[i]
        return None

    def get(self, name: str, owners: Iterable[str]) -> Signal:
        """As :meth:`find`, but an unknown name is an error.

        :raises UnknownSignalError: listing what the owners have.
        """
        owners = tuple(owners)
        sig = self.find(name, owners)
        if sig is None:
            have = ", ".join(self.names(owners))
            raise UnknownSignalError(f"unknown signal {name!r}; known: {have}")
        return sig

    def index(self, sig: Signal) -> int:
        """Position of ``sig`` in :attr:`signals` (the index-based accessor)."""
        return self._by_key[(sig.owner, sig.name)]

    def names(self, owners: Iterable[str], writable: bool | None = None) -> list[str]:
        """Names under ``owners`` (only writable or read-only ones when ``writable`` is set)."""
        wanted = set(owners)
        return [
            s.name
            for s in self.signals
            if s.owner in wanted and (writable is None or s.writable == writable)
        ]


#: unit of a signal from the end of its name
UNIT_SUFFIXES = (
    ("_rad_s", "rad/s"), ("_nm", "N*m"), ("_bar", "bar"), ("_w", "W"), ("_c", "degC"),
    ("_rpm", "rpm"), ("_s", "s"), ("_ma", "mA"),
)  # fmt: skip


def unit_of(name: str) -> str:
    """Return the unit a signal's name ends with (``pressure_bar.K81`` -> ``bar``), else ``""``."""
    stem = name.split(".", 1)[0]
    return next((u for suffix, u in UNIT_SUFFIXES if stem.endswith(suffix)), "")
