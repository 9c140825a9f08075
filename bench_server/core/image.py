"""Process image: named tags, their register encoding, and the image the endpoints serve.

A tag lives in one Modbus table (coils and discrete inputs hold bools; holding and input
registers hold 16-bit words) at a 0-based address.  Register tags have a type (``int16``,
``uint16``, ``int32``, ``float32``), a scale (engineering value = raw * scale; for
``float32`` the scale divides the value before packing) and, for 32-bit types, a word order:
``big`` puts the high word first (Modbus convention, mbpoll ``-B``), ``little`` the low word.
Writable tags may carry a range; values outside it are refused (Modbus exception 03).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence


class Table(StrEnum):
    """Modbus data tables."""

    COIL = "coil"
    DISCRETE_INPUT = "discrete_input"
    HOLDING = "holding"
    INPUT = "input"


class DType(StrEnum):
    """Encoded types."""

    BOOL = "bool"
    INT16 = "int16"
    UINT16 = "uint16"
    INT32 = "int32"
    FLOAT32 = "float32"


BIT_TABLES = (Table.COIL, Table.DISCRETE_INPUT)
WIDTH = {DType.BOOL: 1, DType.INT16: 1, DType.UINT16: 1, DType.INT32: 2, DType.FLOAT32: 2}
LIMITS = {
    DType.INT16: (-(2**15), 2**15 - 1),
    DType.UINT16: (0, 2**16 - 1),
    DType.INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True, slots=True)
class Tag:
    """One named value of the process image."""

    name: str
    table: Table
    address: int
    dtype: DType
    scale: float = 1.0
    word_order: str = "big"
    writable: bool = False
    minimum: float | None = None
    maximum: float | None = None
    s7: str | None = None

    def __post_init__(self) -> None:
        """Check the combination once."""
        if (self.table in BIT_TABLES) != (self.dtype == DType.BOOL):
            raise BenchValueError(f"{self.name}: {self.dtype} does not fit table {self.table}")
        if not 0 <= self.address <= 65535 - WIDTH[self.dtype] + 1:
            raise BenchValueError(f"{self.name}: address {self.address} out of 0..65535")
        if self.scale == 0.0 or not math.isfinite(self.scale):
            raise BenchValueError(f"{self.name}: scale must be finite and non-zero")
        if self.word_order not in ("big", "little"):
            raise BenchValueError(f"{self.name}: word_order must be big or little")
        if self.writable and self.table in (Table.DISCRETE_INPUT, Table.INPUT):
            raise BenchValueError(f"{self.name}: {self.table} is read-only in Modbus")

    @property
    def width(self) -> int:
        """Registers (or bits) it occupies."""
        return WIDTH[self.dtype]

    def in_range(self, value: float) -> bool:
        """Whether a written value is acceptable."""
        if self.dtype == DType.BOOL:
            return value in (0, 1)
        if not math.isfinite(value):
            return False
        lo, hi = self.minimum, self.maximum
        return (lo is None or value >= lo) and (hi is None or value <= hi)

    def encode(self, value: float) -> tuple[int, ...]:
        """Engineering value -> register words (or one bit).

        :raises ValueError: if the value does not fit the type.
        """
        if self.dtype == DType.BOOL:
            return (1 if value else 0,)
        if self.dtype == DType.FLOAT32:
            raw = struct.pack(">f", value / self.scale)
        else:
            n = round(value / self.scale)
            lo, hi = LIMITS[self.dtype]
            if not lo <= n <= hi:
                raise BenchValueError(
                    f"{self.name}: {value} does not fit {self.dtype} with scale {self.scale}"
                )
            if self.dtype == DType.INT32:
                raw = struct.pack(">i", n)
            else:
                return (n & 0xFFFF,)
        hi_w, lo_w = struct.unpack(">HH", raw)
        return (hi_w, lo_w) if self.word_order == "big" else (lo_w, hi_w)

    def decode(self, words: tuple[int, ...] | list[int]) -> float:
        """Register words (or one bit) -> engineering value."""
        if self.dtype == DType.BOOL:
            return 1.0 if words[0] else 0.0
        if self.dtype == DType.UINT16:
            return words[0] * self.scale
        if self.dtype == DType.INT16:
            w = words[0]
            return (w - 0x10000 if w & 0x8000 else w) * self.scale
        hi_w, lo_w = (words[0], words[1]) if self.word_order == "big" else (words[1], words[0])
        raw = struct.pack(">HH", hi_w, lo_w)
        if self.dtype == DType.INT32:
            return float(struct.unpack(">i", raw)[0]) * self.scale
        return float(struct.unpack(">f", raw)[0]) * self.scale


def check_map(tags: list[Tag]) -> None:
    """Refuse duplicate names and overlapping addresses within a table.

    :raises ValueError: naming both tags.
    """
    names: set[str] = set()
    used: dict[tuple[Table, int], str] = {}
    for t in tags:
        if t.name in names:
            raise BenchValueError(f"tag {t.name} defined twice")
        names.add(t.name)
        for a in range(t.address, t.address + t.width):
            other = used.get((t.table, a))
            if other is not None:
                raise BenchValueError(f"tags {other} and {t.name} overlap at {t.table} {a}")
            used[(t.table, a)] = t.name


ILLEGAL_ADDRESS = 0x02
ILLEGAL_VALUE = 0x03


class ProcessImage:
    """Register image over a tag map; the cycle is its only writer.

    The cycle publishes actual values with :meth:`publish`; an endpoint serves :meth:`read`
    and validates writes with :meth:`check_write`, which returns the decoded
    ``(name, value)`` pairs for the cycle to apply at its boundary (or a Modbus exception
    code: 02 for an address outside a writable tag or a write that splits a tag, 03 for a
    value out of range).

    Publishing can also be lazy: :meth:`bind` the names and a provider of their current
    values and :meth:`invalidate` the image once per cycle; the first read after that
    encodes all of them at once (one ``struct.pack``).  The cycle then pays nothing when
    nobody reads, and a read still sees the state of the last completed cycle (reads and
    cycles share one thread).

    :param tags: the tag map (checked for overlaps).
    """

    def __init__(self, tags: list[Tag]) -> None:
        """Build the empty image."""
        check_map(tags)
        self._provider: Callable[[], Sequence[float]] | None = None
        self._names: tuple[str, ...] = ()
        self._plan: list[tuple[dict[int, int], int]] = []
        self._fmt = struct.Struct(">")
        self._stale = False
        self.refreshes = 0
        self.tags = {t.name: t for t in tags}
        self.words: dict[Table, dict[int, int]] = {tb: {} for tb in Table}
        self._at: dict[tuple[Table, int], Tag] = {}
        for t in tags:
            for a in range(t.address, t.address + t.width):
                self._at[(t.table, a)] = t
                self.words[t.table][a] = 0

    def bind(self, names: Sequence[str], provider: Callable[[], Sequence[float]]) -> None:
        """Set the tags refreshed lazily and the provider of their values, in that order."""
        codes = {DType.BOOL: "H", DType.INT16: "h", DType.UINT16: "H", DType.INT32: "i",
                 DType.FLOAT32: "f"}  # fmt: skip
        self._names = tuple(names)
        self._plan = []
        fmt = ">"
        for n in self._names:
            t = self.tags[n]
            fmt += codes[t.dtype]
            order = range(t.width) if t.word_order == "big" else reversed(range(t.width))
            self._plan += [(self.words[t.table], t.address + i) for i in order]
        self._fmt = struct.Struct(fmt)
        self._words = struct.Struct(f">{len(self._plan)}H")
        self._provider = provider
        self._stale = True

    def invalidate(self) -> None:
        """Cycle side: the values changed; the next read asks the provider."""
        self._stale = True

    def _fresh(self) -> None:
        if self._stale and self._provider is not None:
            self._stale = False
            self.refreshes += 1
            values = self._provider()
            raw: list[float] = []
            try:
                for n, v in zip(self._names, values, strict=True):
                    t = self.tags[n]
                    if t.dtype == DType.BOOL:
                        raw.append(1 if v else 0)
                    elif t.dtype == DType.FLOAT32:
                        raw.append(v / t.scale if t.scale != 1.0 else v)
                    else:
                        raw.append(round(v / t.scale))
                words = self._words.unpack(self._fmt.pack(*raw))
            except (ValueError, OverflowError, struct.error):  # out of a type: tag by tag
                for n, v in zip(self._names, values, strict=True):
                    self.publish(n, v)
                return
            for (table, address), w in zip(self._plan, words, strict=True):
                table[address] = w

    def publish(self, name: str, value: float) -> None:
        """Cycle side: store a tag's value (clamped into its type where needed)."""
        t = self.tags[name]
        try:
            words = t.encode(value)
        except (ValueError, OverflowError):  # beyond the type (or not a number): saturate
            if t.dtype == DType.FLOAT32:
                words = t.encode(math.copysign(math.inf, value))
            else:
                lo, hi = LIMITS[t.dtype]
                n = 0.0 if math.isnan(value) else value / t.scale
                words = t.encode((lo if n < lo else hi if n > hi else round(n)) * t.scale)
        for i, w in enumerate(words):
            self.words[t.table][t.address + i] = w

    def values(self) -> dict[str, float]:
        """Every tag's engineering value now: the provider's, unencoded, where it is bound."""
        out = dict(zip(self._names, self._provider(), strict=True)) if self._provider else {}
        for name in self.tags:
            if name not in out:
                out[name] = self.value(name)
        return out

    def value(self, name: str) -> float:
        """Decode a tag from the image."""
        self._fresh()
        t = self.tags[name]
        return t.decode([self.words[t.table][t.address + i] for i in range(t.width)])

    def read(self, table: Table, address: int, count: int) -> list[int] | int:
        """Words (or bits) ``address .. address+count-1``, or 02 if one is unmapped."""
        self._fresh()
        words = self.words[table]
        out = []
        for a in range(address, address + count):
            if a not in words:
                return ILLEGAL_ADDRESS
            out.append(words[a])
        return out

    def check_write(
        self, table: Table, address: int, values: list[int]
    ) -> list[tuple[str, float]] | int:
        """Validate a write; return the decoded tag values or a Modbus exception code."""
        end = address + len(values)
        done: list[tuple[str, float]] = []
        a = address
        while a < end:
            t = self._at.get((table, a))
            if t is None or not t.writable or t.address != a or a + t.width > end:
                return ILLEGAL_ADDRESS
            words = values[a - address : a - address + t.width]
            value = t.decode(words)
            if not t.in_range(value):
                return ILLEGAL_VALUE
            done.append((t.name, value))
            a += t.width
        return done
