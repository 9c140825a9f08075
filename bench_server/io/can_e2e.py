"""End-to-end protection of one CAN message: the checksum profiles and the alive-counter rule.

The checksum is always computed over the payload bytes **as received** (or as about to be
sent), never over a re-encoding of decoded signals: bits the DBC does not use are covered as
they are on the bus.  The checksum field is located by the DBC signal's start bit, length and
byte order and zeroed (or left out) in place.  Profiles:

* ``crc8_sae_j1850``: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, no reflection) over
  all DLC payload bytes with the checksum field's bits zeroed, followed by the CAN id as two
  big-endian bytes (``id >> 8``, ``id & 0xFF``);
* ``autosar_p1``: AUTOSAR E2E Profile 1 style, Data ID mode "both": the same CRC (AUTOSAR
  ``Crc_CalculateCRC8``) over the 16-bit data id low byte first, then high byte, then the
  payload bytes in order without the CRC byte (the checksum must be a byte-aligned 8-bit field);
* ``none``: no checksum is checked or filled.

Alive counter (4 bits, mod 16): with ``delta = (received - last accepted) mod 16``,

* ``delta == 0``: a repeat, refused (stale);
* ``1 <= delta <= max_delta_counter``: accepted; ``delta - 1`` frames were lost;
* ``delta > max_delta_counter``: refused as a wrong sequence; the received value becomes the
  reference, so a restarted sender is accepted again from its next frame (AUTOSAR's
  re-synchronisation, without a sync-counter).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from crccheck.crc import Crc8SaeJ1850  # type: ignore[import-untyped]

from bench_server.core.errors import BenchValueError

Profile = Literal["crc8_sae_j1850", "autosar_p1", "none"]
PROFILES: tuple[Profile, ...] = ("crc8_sae_j1850", "autosar_p1", "none")
COUNTER_MODULO = 16


class MatrixError(BenchValueError):
    """The DBC or the mapping is unusable; the message names the signal."""


class _Crc8Register(Crc8SaeJ1850):  # type: ignore[misc]
    """The same polynomial with neither init nor xorout: one byte's step of the register."""

    _initvalue = 0x00
    _xor_output = 0x00


#: crccheck's register step per byte value, taken once (its ``calc`` costs ~15 us a frame)
_TABLE = tuple(int(_Crc8Register.calc(bytes([i]))) for i in range(256))


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF (check value of b"123456789": 0x4B)."""
    crc, table = 0xFF, _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def field_bits(start: int, length: int, byte_order: str) -> tuple[int, ...]:
    """Payload bit indices (``8 * byte + bit``, bit 0 = LSB) of a DBC field, LSB first.

    ``start`` is the DBC start bit: the LSB for little endian (Intel), the MSB in the DBC's
    sawtooth numbering for big endian (Motorola).
    """
    if byte_order == "little_endian":
        return tuple(range(start, start + length))
    msb_first = []
    pos = start
    for _ in range(length):
        msb_first.append(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return tuple(reversed(msb_first))


def read_field(data: bytes, bits: tuple[int, ...]) -> int:
    """Return the unsigned value of the field ``bits`` (LSB first) in ``data``."""
    return sum(((data[b // 8] >> (b % 8)) & 1) << i for i, b in enumerate(bits))


def write_field(data: bytes, bits: tuple[int, ...], value: int) -> bytes:
    """Return ``data`` with the field ``bits`` (LSB first) set to ``value``, other bits kept."""
    if len(bits) == 8 and bits[0] % 8 == 0 and bits[7] == bits[0] + 7:  # one whole byte
        out = bytearray(data)
        out[bits[0] // 8] = value & 0xFF
        return bytes(out)
    word = int.from_bytes(data, "little")
    for i, b in enumerate(bits):
        word = word | (1 << b) if (value >> i) & 1 else word & ~(1 << b)
    return word.to_bytes(len(data), "little")


@dataclass(frozen=True)
class E2ESettings:
    """Per-message overrides from the configuration; ``None`` = the matrix-wide default."""

    profile: Profile | None = None
    data_id: int | None = None
    max_delta_counter: int | None = None


@dataclass(frozen=True)
class E2E:
    """The resolved protection of one message.

    :param profile: checksum profile.
    :param crc_bits: the checksum field's bits (LSB first); empty = no checksum signal.
    :param data_id: AUTOSAR data id (``autosar_p1`` only).
    :param max_delta_counter: largest accepted alive-counter step (1..15).
    """

    profile: Profile
    crc_bits: tuple[int, ...]
    data_id: int = 0
    max_delta_counter: int = COUNTER_MODULO - 1

    @property
    def checked(self) -> bool:
        """Whether a checksum is checked on receive and filled on transmit."""
        return self.profile != "none" and bool(self.crc_bits)

    def crc(self, data: bytes, frame_id: int) -> int:
        """Return the checksum of payload ``data`` (its current checksum field is ignored)."""
        zeroed = write_field(data, self.crc_bits, 0)
        if self.profile == "autosar_p1":
            at = self.crc_bits[0] // 8
            head = bytes([self.data_id & 0xFF, (self.data_id >> 8) & 0xFF])
            return crc8_sae_j1850(head + zeroed[:at] + zeroed[at + 1 :])
        return crc8_sae_j1850(zeroed + (frame_id & 0xFFFF).to_bytes(2, "big"))

    def verify(self, data: bytes, frame_id: int) -> bool:
        """Whether the checksum field of the received ``data`` is right."""
        return read_field(data, self.crc_bits) == self.crc(data, frame_id)

    def protect(self, data: bytes, frame_id: int) -> bytes:
        """Return ``data`` with its checksum field filled."""
        return write_field(data, self.crc_bits, self.crc(data, frame_id))


def resolve(
    name: str,
    crc_field: tuple[int, int, str] | None,
    settings: E2ESettings,
    default_profile: Profile,
    default_max_delta: int,
) -> E2E:
    """Resolve the protection of message ``name``; ``crc_field`` = (start, length, byte order).

    :raises MatrixError: ``autosar_p1`` without a byte-aligned 8-bit checksum or a data id.
    """
    profile = settings.profile or default_profile
    bits = field_bits(*crc_field) if crc_field else ()
    if profile == "autosar_p1":
        aligned = len(bits) == 8 and bits[0] % 8 == 0 and bits == tuple(range(bits[0], bits[0] + 8))
        if not aligned:
            raise MatrixError(f"e2e.{name}: autosar_p1 needs a byte-aligned 8-bit checksum")
        if settings.data_id is None:
            raise MatrixError(f"e2e.{name}: autosar_p1 needs a data_id")
    max_delta = settings.max_delta_counter or default_max_delta
    if not 1 <= max_delta < COUNTER_MODULO:
        raise MatrixError(f"e2e.{name}: max_delta_counter must be 1..15, not {max_delta}")
    return E2E(profile, bits, settings.data_id or 0, max_delta)
