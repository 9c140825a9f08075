"""The process image at S7 addresses: data blocks, byte offsets, bits, S7 types.

Every tag of the tag map has, next to its Modbus address, an S7 address in Siemens' absolute
notation: ``DB1.DBX0.3`` (a BOOL, byte 0 bit 3), ``DB1.DBW2`` (a 16-bit word at byte 2),
``DB2.DBD4`` (a 32-bit double word at byte 4).  The S7 type follows from the tag's type:

=========  =======  =====================================
tag type   S7 type  bytes (big-endian, as S7 stores them)
=========  =======  =====================================
bool       BOOL     one bit
int16      INT      2, two's complement
uint16     WORD     2
int32      DINT     4, two's complement
float32    REAL     4, IEEE 754
=========  =======  =====================================

and the scale is the tag's own (engineering value = raw * scale), so an S7 client reads the
raw values a Modbus client reads.  The Modbus word order does not apply: S7 is big-endian.

A map that gives no tag an ``s7`` address gets the default layout (:func:`default_layout`):
the writable tags (commands) in DB1, the read-only BOOL and WORD tags (status and faults) in
DB3, the other read-only tags (actual values) in DB2; in each, in the tag map's order, BOOLs
packed eight to a byte, words and double words at even offsets, as S7 aligns them.  A map
that gives any tag an address serves only the tags that have one.

A data block holds either writable tags or read-only ones, never both, so a write to a block
of actual values is refused as a whole (:meth:`S7Map.check_write`).
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import BenchValueError
from bench_server.core.image import LIMITS, DType

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from bench_server.core.image import Tag

S7_TYPE = {DType.BOOL: "BOOL", DType.INT16: "INT", DType.UINT16: "WORD", DType.INT32: "DINT",
           DType.FLOAT32: "REAL"}  # fmt: skip
SIZE = {DType.BOOL: 0, DType.INT16: 2, DType.UINT16: 2, DType.INT32: 4, DType.FLOAT32: 4}
WIDTH_LETTER = {0: "X", 2: "W", 4: "D"}
CODE = {DType.INT16: ">h", DType.UINT16: ">H", DType.INT32: ">i", DType.FLOAT32: ">f"}
FLOAT32_MAX = 3.4028234663852886e38
COMMANDS_DB, VALUES_DB, STATUS_DB = 1, 2, 3
_ADDRESS = re.compile(r"DB(\d+)\.DB([XWD])(\d+)(?:\.(\d))?")

# item return codes of S7comm (the same a Siemens CPU and snap7 answer)
ACCESS_DENIED = 0x03  # the object may not be written (a read-only tag, a value out of range)
OUT_OF_RANGE = 0x05  # the address lies outside the data block
INCONSISTENT = 0x07  # the write splits a tag, or its data length does not match
NOT_AVAILABLE = 0x0A  # no such data block (or an area the bench does not serve)


@dataclass(frozen=True, slots=True)
class S7Address:
    """Where a tag lives: data block, byte offset, bit (BOOL only) and size in bytes (0: BOOL)."""

    db: int
    offset: int
    bit: int = 0
    size: int = 0

    def __str__(self) -> str:
        """Siemens' notation: ``DB1.DBX0.3``, ``DB1.DBW2``, ``DB2.DBD4``."""
        s = f"DB{self.db}.DB{WIDTH_LETTER[self.size]}{self.offset}"
        return f"{s}.{self.bit}" if self.size == 0 else s


def parse_address(text: str, dtype: DType) -> S7Address:
    """Parse ``DB<n>.DBX<byte>.<bit>`` / ``DBW<byte>`` / ``DBD<byte>`` for a tag of ``dtype``.

    :raises BenchValueError: naming what does not fit (syntax, width for the type, a bit
        beyond 7, an odd offset of a word, DB 0 or beyond 65535).
    """
    m = _ADDRESS.fullmatch(text.strip().upper())
    if m is None:
        raise BenchValueError(
            f"s7 address {text!r} is not DB<n>.DBX<byte>.<bit>, DB<n>.DBW<byte> or DB<n>.DBD<byte>"
        )
    db, letter, offset, bit = int(m[1]), m[2], int(m[3]), m[4]
    size = SIZE[dtype]
    if letter != WIDTH_LETTER[size]:
        want = f"DB{WIDTH_LETTER[size]}"
        raise BenchValueError(f"s7 address {text!r}: a {S7_TYPE[dtype]} needs {want}")
    if (bit is None) != (size != 0) or (bit is not None and int(bit) > 7):
        raise BenchValueError(f"s7 address {text!r}: a BOOL needs a bit 0..7, nothing else does")
    if not 1 <= db <= 65535 or offset > 65535 - max(size, 1) + 1:
        raise BenchValueError(f"s7 address {text!r}: DB 1..65535, byte 0..65535")
    if size and offset % 2:
        raise BenchValueError(f"s7 address {text!r}: words and double words start at even bytes")
    return S7Address(db, offset, int(bit or 0), size)


def default_layout(tags: Sequence[Tag]) -> dict[str, S7Address]:
    """Place a map without S7 addresses: DB1 commands, DB2 values, DB3 status."""
    ends: dict[int, int] = {}  # next free byte per DB
    bits: dict[int, tuple[int, int]] = {}  # open BOOL byte per DB: (offset, next bit)
    out: dict[str, S7Address] = {}
    for t in tags:
        status = t.dtype in (DType.BOOL, DType.UINT16)
        db = COMMANDS_DB if t.writable else STATUS_DB if status else VALUES_DB
        end = ends.get(db, 0)
        if t.dtype == DType.BOOL:
            at, bit = bits.get(db, (end, 8))
            if bit == 8:
                at, bit = end, 0
                ends[db] = end + 1
            out[t.name] = S7Address(db, at, bit, 0)
            bits[db] = (at, bit + 1)
            continue
        at = end + end % 2
        out[t.name] = S7Address(db, at, 0, SIZE[t.dtype])
        ends[db] = at + SIZE[t.dtype]
        bits.pop(db, None)  # the next BOOL opens a byte after this word
    return out


class S7Map:
    """The tags at their S7 addresses: the data blocks' sizes, encoding, and write checks.

    :param tags: the tag map (their ``s7`` addresses, or the default layout when none has one).
    :raises BenchValueError: for overlapping addresses, or a block with writable and read-only
        tags both, naming the tags.
    """

    def __init__(self, tags: Sequence[Tag]) -> None:
        """Place every tag; check the blocks."""
        given = {t.name: parse_address(t.s7, t.dtype) for t in tags if t.s7 is not None}
        self.at = given if given else default_layout(tags)
        self.tags = {t.name: t for t in tags if t.name in self.at}
        self.sizes: dict[int, int] = {}
        self.writable: dict[int, bool] = {}
        used: dict[tuple[int, int, int], str] = {}  # (db, byte, bit or -1) -> tag
        for name, a in self.at.items():
            t = self.tags[name]
            if self.writable.setdefault(a.db, t.writable) != t.writable:
                raise BenchValueError(
                    f"DB{a.db} holds writable and read-only tags ({name}); give each its own block"
                )
            cells = [(a.db, a.offset, a.bit)] if a.size == 0 else [
                (a.db, a.offset + i, -1) for i in range(a.size)
            ]  # fmt: skip
            for db, byte, bit in cells:
                clash = used.get((db, byte, bit)) or (
                    used.get((db, byte, -1)) if bit >= 0 else
                    next((n for (d, b, x), n in used.items() if (d, b) == (db, byte)), None)
                )  # fmt: skip
                if clash is not None:
                    raise BenchValueError(f"tags {clash} and {name} overlap at {a}")
                used[(db, byte, bit)] = name
            end = a.offset + max(a.size, 1)
            self.sizes[a.db] = max(self.sizes.get(a.db, 0), end + end % 2)
        self._bools = {db: [(n, a) for n, a in self.at.items() if a.db == db and a.size == 0]
                       for db in self.sizes}  # fmt: skip
        self._words = {db: [(n, a) for n, a in self.at.items() if a.db == db and a.size]
                       for db in self.sizes}  # fmt: skip
        self._plans = {db: self._compile(db) for db in self.sizes}
        self._bit_of = {(a.db, a.offset, a.bit): n for n, a in self.at.items() if a.size == 0}
        self._word_at = {(a.db, a.offset): n for n, a in self.at.items() if a.size}

    def _compile(self, db: int) -> tuple[struct.Struct, list[Any]]:
        """One struct for a whole block: its cells in offset order, gaps as pad bytes."""
        cells: list[tuple[int, Any]] = [
            (a.offset, (self.tags[n], a.size)) for n, a in self._words[db]
        ]
        bits: dict[int, list[tuple[str, int]]] = {}
        for n, a in self._bools[db]:
            bits.setdefault(a.offset, []).append((n, a.bit))
        cells += [(offset, names) for offset, names in bits.items()]
        fmt, pos, plan = ">", 0, []
        for offset, cell in sorted(cells, key=lambda c: c[0]):
            fmt += "x" * (offset - pos)
            if isinstance(cell, list):
                fmt, pos = fmt + "B", offset + 1
            else:
                fmt, pos = fmt + CODE[cell[0].dtype][1], offset + cell[1]
            plan.append(cell)
        return struct.Struct(fmt + "x" * (self.sizes[db] - pos)), plan

    def encode(self, values: Mapping[str, float]) -> dict[int, bytes]:
        """Every data block's bytes for the tags' engineering ``values`` (a name -> value map).

        Values beyond a type saturate (NaN: 0), as the Modbus image does.
        """
        out: dict[int, bytes] = {}
        for db, (st, plan) in self._plans.items():
            args: list[float | int] = []
            try:
                for cell in plan:
                    if isinstance(cell, list):
                        args.append(sum(1 << bit for name, bit in cell if values[name]))
                    else:
                        t = cell[0]
                        v = values[t.name] / t.scale
                        args.append(v if t.dtype == DType.FLOAT32 else round(v))
                out[db] = st.pack(*args)
            except (ValueError, OverflowError, struct.error):  # beyond a type: tag by tag
                out[db] = self._saturated(db, values)
        return out

    def _saturated(self, db: int, values: Mapping[str, float]) -> bytes:
        buf = bytearray(self.sizes[db])
        for name, a in self._bools[db]:
            if values[name]:
                buf[a.offset] |= 1 << a.bit
        for name, a in self._words[db]:
            t = self.tags[name]
            struct.pack_into(CODE[t.dtype], buf, a.offset, raw(t, values[name]))
        return bytes(buf)

    def same(self, name: str, a: float, b: float) -> bool:
        """Whether two values of a tag are stored as the same bits."""
        t = self.tags[name]
        if t.dtype == DType.BOOL:
            return bool(a) == bool(b)
        code = CODE[t.dtype]
        return struct.pack(code, raw(t, a)) == struct.pack(code, raw(t, b))

    def check_write(
        self, db: int, start: int, data: bytes, current: bytes, bit: int | None = None
    ) -> list[tuple[str, float]] | int:
        """Validate a client's write; return the ``(tag, value)`` pairs, or an item return code.

        :param db: the data block written.
        :param start: its first byte.
        :param data: the bytes written (for a BIT write: one byte, 0 or 1).
        :param current: the block's present bytes (a BOOL counts as written when it changes).
        :param bit: the bit number of a BIT write (None: a byte-wise write).
        """
        size = self.sizes.get(db)
        if size is None:
            return NOT_AVAILABLE
        if start + max(len(data), 1) > size:
            return OUT_OF_RANGE
        if not self.writable[db]:
            return ACCESS_DENIED
        if bit is not None:
            name = self._bit_of.get((db, start, bit))
            if name is None:
                return ACCESS_DENIED
            return [(name, 1.0 if data[0] & 1 else 0.0)]
        done: list[tuple[str, float]] = []
        i = 0
        while i < len(data):
            at = start + i
            word = self._word_at.get((db, at))
            if word is not None:
                t = self.tags[word]
                n = SIZE[t.dtype]
                if i + n > len(data):
                    return INCONSISTENT
                value = t.decode(list(struct.unpack(f">{n // 2}H", data[i : i + n])))
                if not t.in_range(value):
                    return ACCESS_DENIED
                done.append((word, value))
                i += n
                continue
            if self._inside(db, at):
                return INCONSISTENT  # starts in the middle of a word
            names = [self._bit_of.get((db, at, b)) for b in range(8)]
            if not any(names):
                return ACCESS_DENIED  # a byte no tag owns
            changed = data[i] ^ current[at]
            for b, name in enumerate(names):
                if name is None:
                    if data[i] >> b & 1:
                        return ACCESS_DENIED  # a bit no tag owns
                elif changed >> b & 1:
                    done.append((name, float(data[i] >> b & 1)))
            i += 1
        return done

    def _inside(self, db: int, at: int) -> bool:
        """Whether byte ``at`` of ``db`` lies inside a word or double word (not its first byte)."""
        for k in (1, 2, 3):
            name = self._word_at.get((db, at - k))
            if name is not None and k < SIZE[self.tags[name].dtype]:
                return True
        return False

    def rows(self) -> list[tuple[str, str, str, bool]]:
        """``(tag, address, S7 type, writable)`` in address order, for the docs and ``describe``."""
        order = sorted(self.at.items(), key=lambda kv: (kv[1].db, kv[1].offset, kv[1].bit))
        return [(n, str(a), S7_TYPE[self.tags[n].dtype], self.tags[n].writable) for n, a in order]


def raw(tag: Tag, value: float) -> float | int:
    """Return the raw number S7 stores for ``value`` (scaled; saturated; NaN: 0)."""
    if tag.dtype == DType.FLOAT32:
        v = value / tag.scale if tag.scale != 1.0 else value
        return v if abs(v) <= FLOAT32_MAX or math.isnan(v) else math.copysign(math.inf, v)
    if math.isnan(value):
        return 0
    lo, hi = LIMITS[tag.dtype]
    n = value / tag.scale
    return lo if n <= lo else hi if n >= hi else round(n)
