"""Precompiled packers of the cyclic transmit messages (the hot path of ``CanMatrix.due``).

``cantools``' ``Message.encode`` builds dictionaries, looks up choices and goes through
``bitstruct`` on every call.  A :class:`CompiledPacker` does the same arithmetic with the
constants of each signal taken from the DBC once at start-up:

* the physical value is clamped to the DBC ``[minimum|maximum]`` (as ``max``/``min`` do);
* it is converted to raw exactly as cantools' conversions do: ``round(v)`` for scale 1 and
  offset 0, the ``divmod`` rule of ``LinearIntegerConversion`` for integer scale and offset,
  ``round((v - offset) / scale)`` otherwise, no rounding for float signals;
* an integer raw value outside the field's range raises :class:`OverflowError`, as bitstruct
  does under ``strict=False``; a float beyond the single-precision range becomes infinity, as
  bitstruct's C cast does;
* integers are masked to the field (two's complement for signed ones), floats taken as their
  IEEE-754 bits, and ORed into the payload as one integer: Intel fields shifted into the
  payload read little-endian, Motorola fields into the payload read big-endian (the DBC start
  bit is the MSB in the sawtooth numbering).

Signals not mapped to a TCU value are sent as physical 0, a constant.  A layout this does not
cover (multiplexed or container messages, float fields of other than 32 or 64 bits, overlapping
fields) or one whose compiled result differs from cantools on a few probe values gets a
:class:`CantoolsPacker` instead, chosen by :func:`compile_packer`.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Any, Protocol

from bench_server.io.can_e2e import field_bits

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

__all__ = ["CantoolsPacker", "CompiledPacker", "Packer", "compile_packer"]

#: conversion kinds of a compiled signal (cantools' conversion classes)
_IDENTITY, _LINEAR_INT, _LINEAR, _FLOAT = 0, 1, 2, 3
_FLOAT_STRUCTS = {32: struct.Struct(">f"), 64: struct.Struct(">d")}
_PROBES = (0.0, 1.0, -1.0, 0.5, -0.5, 1e9, -1e9)


class Packer(Protocol):
    """Encoder of one transmit message from TCU values and the alive counter."""

    compiled: bool
    counter_signal: str | None

    def pack(self, value: Callable[[str], float], counter: int) -> bytes:
        """Return the payload (checksum field as the DBC values make it, not yet protected)."""
        ...


class CantoolsPacker:
    """Encode with cantools ``Message.encode(strict=False)``: any layout, slow.

    :param msg: the cantools message.
    :param signals: (TCU value name, cantools signal) of the mapped signals.
    :param counter_signal: name of the alive-counter signal, ``None`` if the message has none.
    """

    compiled = False

    def __init__(
        self, msg: Any, signals: Sequence[tuple[str, Any]], counter_signal: str | None
    ) -> None:
        """Keep the message and its mapping."""
        self.msg = msg
        self.signals = list(signals)
        self.counter_signal = counter_signal

    def pack(self, value: Callable[[str], float], counter: int) -> bytes:
        """Return the payload of the values ``value(name)`` (clamped) and ``counter``."""
        data: dict[str, float] = {s.name: 0 for s in self.msg.signals}
        for name, sig in self.signals:
            v = value(name)
            lo, hi = sig.minimum, sig.maximum
            if lo is not None:
                v = max(lo, v)
            if hi is not None:
                v = min(hi, v)
            data[sig.name] = v
        if self.counter_signal is not None:
            data[self.counter_signal] = counter
        return bytes(self.msg.encode(data, strict=False))


def _kind(sig: Any) -> int:
    """Return the conversion kind cantools' ``BaseConversion.factory`` picks for ``sig``."""
    if sig.is_float:
        return _FLOAT
    scale, offset = sig.scale, sig.offset
    if scale == 1 and offset == 0:
        return _IDENTITY
    if _is_integer(scale) and _is_integer(offset):
        return _LINEAR_INT
    return _LINEAR


def _is_integer(x: float) -> bool:
    return isinstance(x, int) or (isinstance(x, float) and x.is_integer())


class _Field:
    """The constants of one signal's field: conversion, raw range, mask and position."""

    def __init__(self, sig: Any, length_bytes: int) -> None:
        """Take the constants of ``sig`` in a message of ``length_bytes`` bytes.

        :raises ValueError: a layout a compiled packer does not cover.
        """
        self.kind = _kind(sig)
        self.scale: float = sig.scale
        self.offset: float = sig.offset
        self.lo: float | None = sig.minimum
        self.hi: float | None = sig.maximum
        n: int = sig.length
        if self.kind == _LINEAR_INT:
            self.scale, self.offset = int(sig.scale), int(sig.offset)
        if self.kind == _FLOAT and n not in _FLOAT_STRUCTS:
            raise ValueError(f"{sig.name}: {n}-bit float")
        self.fmt = _FLOAT_STRUCTS.get(n)
        self.mask = (1 << n) - 1
        half = 1 << (n - 1)
        self.rmin, self.rmax = (-half, half - 1) if sig.is_signed else (0, self.mask)
        self.big: bool = sig.byte_order == "big_endian"
        self.shift: int = sig.start
        if self.big:
            network = 8 * (sig.start // 8) + 7 - sig.start % 8
            self.shift = 8 * length_bytes - network - n
        if self.shift < 0 or self.shift + n > 8 * length_bytes:
            raise ValueError(f"{sig.name}: outside the message")

    def bits(self, v: float) -> int:
        """Return the field's bits (at their place) for physical value ``v``, not clamped.

        :raises OverflowError: an integer raw value outside the field.
        """
        if self.kind == _FLOAT:
            identity = self.scale == 1 and self.offset == 0
            return _float_bits(self, v if identity else (v - self.offset) / self.scale)
        return (_int_raw(self, v) & self.mask) << self.shift


def _int_raw(f: _Field, v: float) -> int:
    """Return the integer raw value of ``v`` (cantools' rule of ``f.kind``), range-checked."""
    if f.kind == _IDENTITY:
        r = round(v)
    elif f.kind == _LINEAR_INT:
        x = v - f.offset
        q, rem = divmod(x, f.scale)
        r = round(q if rem == 0 else x / f.scale)
    else:  # _LINEAR
        r = round((v - f.offset) / f.scale)
    if r < f.rmin or r > f.rmax:
        raise OverflowError(f"raw value {r} out of range")
    return int(r)


def _float_bits(f: _Field, raw: float) -> int:
    """Return the IEEE-754 bits of ``raw`` at the field's place (infinity past the range)."""
    assert f.fmt is not None
    try:
        packed = f.fmt.pack(raw)
    except OverflowError:  # bitstruct casts in C: a too large value becomes infinity
        packed = f.fmt.pack(math.copysign(math.inf, raw))
    return int.from_bytes(packed, "big") << f.shift


class CompiledPacker:
    """Encode with constants precomputed from the DBC (see the module docstring).

    :param msg: the cantools message.
    :param signals: (TCU value name, cantools signal) of the mapped signals.
    :param counter_signal: name of the alive-counter signal, ``None`` if the message has none.
    :raises ValueError: a layout it does not cover.
    """

    compiled = True

    def __init__(
        self, msg: Any, signals: Sequence[tuple[str, Any]], counter_signal: str | None
    ) -> None:
        """Precompute the fields, the constant of the unmapped signals, the byte orders."""
        if msg.is_multiplexed() or getattr(msg, "is_container", False):
            raise ValueError(f"{msg.name}: multiplexed or container message")
        n = msg.length
        self.length = n
        self.counter_signal = counter_signal
        taken: set[int] = set()
        for sig in msg.signals:
            bits = set(field_bits(sig.start, sig.length, sig.byte_order))
            if bits & taken:
                raise ValueError(f"{msg.name}: overlapping signals")
            taken |= bits
        by_sig: dict[str, str] = {s.name: name for name, s in signals}  # the last one wins
        if counter_signal is not None:
            by_sig.pop(counter_signal, None)  # the counter overrides a mapped value
        fields = {s.name: _Field(s, n) for s in msg.signals}
        self._slots = [
            (name, f.lo, f.hi, f.kind, f.offset, f.scale, f.rmin, f.rmax, f.mask, f.shift, f.big, f)
            for s, name in by_sig.items()
            for f in (fields[s],)
        ]
        self._counter = None if counter_signal is None else fields[counter_signal]
        le = be = 0
        for s in msg.signals:
            if s.name in by_sig or s.name == counter_signal:
                continue
            f = fields[s.name]
            if f.big:
                be |= f.bits(0)
            else:
                le |= f.bits(0)
        self._le, self._be = le, be
        self._has_be = any(f.big for f in fields.values())

    def pack(self, value: Callable[[str], float], counter: int) -> bytes:
        """Return the payload of the values ``value(name)`` (clamped) and ``counter``."""
        le, be = self._le, self._be
        for name, lo, hi, kind, offset, scale, rmin, rmax, mask, shift, big, f in self._slots:
            v = value(name)
            if lo is not None and not v > lo:  # max(lo, v)
                v = lo
            if hi is not None and not v < hi:  # min(hi, v)
                v = hi
            if kind == _LINEAR:
                r = round((v - offset) / scale)
            elif kind == _IDENTITY:
                r = round(v)
            elif kind == _FLOAT:
                if big:
                    be |= f.bits(v)
                else:
                    le |= f.bits(v)
                continue
            else:
                r = _int_raw(f, v)
            if r < rmin or r > rmax:
                raise OverflowError(f"{name}: raw value {r} out of range")
            if big:
                be |= (r & mask) << shift
            else:
                le |= (r & mask) << shift
        c = self._counter
        if c is not None:
            if c.big:
                be |= c.bits(counter)
            else:
                le |= c.bits(counter)
        if self._has_be:
            le |= int.from_bytes(be.to_bytes(self.length, "big"), "little")
        return le.to_bytes(self.length, "little")


def _agrees(a: Packer, b: Packer, modulo: int) -> bool:
    """Return whether ``a`` and ``b`` give the same payloads (or both fail) on probe values."""
    for i, p in enumerate(_PROBES):

        def value(_name: str, p: float = p) -> float:
            return p

        results: list[bytes | None] = []
        for packer in (a, b):
            try:
                results.append(packer.pack(value, i % modulo))
            except (ArithmeticError, ValueError):
                results.append(None)
        if results[0] != results[1]:
            return False
    return True


def compile_packer(
    msg: Any, signals: Sequence[tuple[str, Any]], counter_signal: str | None, modulo: int = 16
) -> Packer:
    """Return a :class:`CompiledPacker` for ``msg``, or a :class:`CantoolsPacker` if it cannot.

    :param msg: the cantools message.
    :param signals: (TCU value name, cantools signal) of the mapped signals.
    :param counter_signal: name of the alive-counter signal, ``None`` if the message has none.
    :param modulo: alive-counter modulo (the probe counters stay below it).
    """
    slow = CantoolsPacker(msg, signals, counter_signal)
    try:
        fast = CompiledPacker(msg, signals, counter_signal)
    except (ValueError, ArithmeticError):  # a layout it does not cover, or 0 not encodable
        return slow
    return fast if _agrees(fast, slow, modulo) else slow
