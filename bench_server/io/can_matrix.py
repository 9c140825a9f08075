"""The communication matrix: DBC frames <-> named TCU values (cantools, in io/ only).

The mapping between DBC signals and the TCU's values is configuration (``[can.matrix]``), so a
user's own DBC works without code changes.  Per message, when it has the configured counter and
checksum signals (``Alive``, ``Checksum`` by default):

* **checksum**: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the frame's bytes
  with the checksum field zeroed, followed by the CAN id as two big-endian bytes;
* **alive counter**: 4-bit, +1 per frame mod 16; a receiver refuses a repeated value;
* **DLC** must equal the DBC length.

Rejected frames are counted by reason.  A received message is *fresh* for
``timeout_cycles`` x its ``GenMsgCycleTime``; the command is valid only while every mapped
receive message is fresh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cantools
from crccheck.crc import Crc8SaeJ1850  # type: ignore[import-untyped]

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping
    from pathlib import Path

    import can


class MatrixError(BenchValueError):
    """The DBC or the mapping is unusable; the message names the signal."""


def crc8(data: bytes, frame_id: int) -> int:
    """CRC-8/SAE-J1850 over ``data`` and the id (big-endian, 2 bytes)."""
    return int(Crc8SaeJ1850.calc(data + (frame_id & 0xFFFF).to_bytes(2, "big")))


@dataclass
class _Rx:
    msg: Any
    period_s: float
    last_counter: int | None = None
    last_t: float | None = None
    values: dict[str, float] = field(default_factory=dict)


@dataclass
class _Tx:
    msg: Any
    period_s: float
    counter: int = 0
    next_t: float = 0.0


@dataclass
class MatrixCounters:
    """Rejections and traffic per reason."""

    rx_ok: int = 0
    bad_dlc: int = 0
    bad_checksum: int = 0
    stale_counter: int = 0
    counter_jumps: int = 0
    decode_errors: int = 0
    tx: int = 0


class CanMatrix:
    """Decoder of the receive messages and scheduler/encoder of the transmit messages.

    :param dbc_path: the DBC file.
    :param rx_map: TCU input name -> ``"Message.Signal"``.
    :param tx_map: TCU output name -> ``"Message.Signal"``.
    :param counter_signal: alive-counter signal name in protected messages.
    :param checksum_signal: checksum signal name in protected messages.
    :param use_checksum: check and fill checksums.
    :param timeout_cycles: freshness of a received message in cycle times.
    :raises MatrixError: unreadable DBC, unknown message or signal, message without cycle time.
    """

    def __init__(
        self,
        dbc_path: str | Path,
        rx_map: Mapping[str, str],
        tx_map: Mapping[str, str],
        counter_signal: str = "Alive",
        checksum_signal: str = "Checksum",
        use_checksum: bool = True,
        timeout_cycles: float = 3.0,
    ) -> None:
        """Load the DBC and resolve the mapping."""
        try:
            db = cantools.database.load_file(str(dbc_path), strict=True)
        except Exception as err:  # cantools raises parse errors of several kinds
            raise MatrixError(f"cannot load {dbc_path}: {err}") from err
        if not isinstance(db, cantools.database.can.Database):
            raise MatrixError(f"{dbc_path} is not a CAN database")
        self.db: cantools.database.can.Database = db
        self.counter_signal = counter_signal
        self.checksum_signal = checksum_signal
        self.use_checksum = use_checksum
        self.timeout_cycles = timeout_cycles
        self.counters = MatrixCounters()
        self.rx_map = {k: self._resolve(k, v) for k, v in rx_map.items()}
        self.tx_map = {k: self._resolve(k, v) for k, v in tx_map.items()}
        self._rx: dict[int, _Rx] = {}
        for msg, _sig in self.rx_map.values():
            self._rx.setdefault(msg.frame_id, _Rx(msg, self._period(msg)))
        self._tx: dict[int, _Tx] = {}
        for msg, _sig in self.tx_map.values():
            self._tx.setdefault(msg.frame_id, _Tx(msg, self._period(msg)))
        self._tx_signals: dict[int, list[tuple[str, Any]]] = {}
        for name, (msg, sig) in self.tx_map.items():
            self._tx_signals.setdefault(msg.frame_id, []).append((name, sig))

    def _resolve(self, name: str, ref: str) -> tuple[Any, Any]:
        msg_name, _, sig_name = ref.partition(".")
        try:
            msg = self.db.get_message_by_name(msg_name)
        except KeyError as err:
            raise MatrixError(f"{name}: no message {msg_name!r} in the DBC") from err
        for sig in msg.signals:
            if sig.name == sig_name:
                return msg, sig
        raise MatrixError(f"{name}: message {msg_name} has no signal {sig_name!r}")

    @staticmethod
    def _period(msg: Any) -> float:
        if not msg.cycle_time:
            raise MatrixError(f"message {msg.name} has no GenMsgCycleTime")
        return float(msg.cycle_time) / 1000.0

    def _protected(self, msg: Any) -> tuple[bool, bool]:
        names = {s.name for s in msg.signals}
        return self.counter_signal in names, self.use_checksum and self.checksum_signal in names

    @property
    def rx_ids(self) -> frozenset[int]:
        """Ids of the mapped receive messages."""
        return frozenset(self._rx)

    @property
    def max_rx_period_s(self) -> float:
        """Longest cycle time of the receive messages."""
        return max((r.period_s for r in self._rx.values()), default=0.0)

    def receive(self, frame: can.Message, t_s: float) -> bool:
        """Check and decode one frame of a receive id; return whether it was accepted."""
        return self.receive_frame(frame.arbitration_id, bytes(frame.data), t_s)

    def receive_frame(self, can_id: int, data: bytes, t_s: float) -> bool:
        """As :meth:`receive`, for a frame given as its id and payload."""
        rx = self._rx[can_id]
        c = self.counters
        if len(data) != rx.msg.length:
            c.bad_dlc += 1
            return False
        try:
            values = rx.msg.decode(data, decode_choices=False, scaling=True)
        except Exception:  # cantools: malformed payload
            c.decode_errors += 1
            return False
        has_counter, has_crc = self._protected(rx.msg)
        if has_crc:
            raw = dict(values)
            raw[self.checksum_signal] = 0
            expect = crc8(bytes(rx.msg.encode(raw, strict=False)), rx.msg.frame_id)
            if int(values[self.checksum_signal]) != expect:
                c.bad_checksum += 1
                return False
        if has_counter:
            cnt = int(values[self.counter_signal])
            if rx.last_counter is not None:
                if cnt == rx.last_counter:
                    c.stale_counter += 1
                    return False
                if (cnt - rx.last_counter) % 16 != 1:
                    c.counter_jumps += 1  # frames were lost; the value itself is good
            rx.last_counter = cnt
        rx.values = {k: float(v) for k, v in values.items()}
        rx.last_t = t_s
        c.rx_ok += 1
        return True

    def command(self, t_s: float) -> dict[str, float] | None:
        """Return the TCU inputs if every receive message is fresh, else ``None``."""
        for rx in self._rx.values():
            if rx.last_t is None or t_s - rx.last_t > self.timeout_cycles * rx.period_s:
                return None
        return {
            name: self._rx[msg.frame_id].values[sig.name]
            for name, (msg, sig) in self.rx_map.items()
        }

    def due(self, t_s: float, value: Callable[[str], float]) -> list[tuple[int, bytes]]:
        """Encode the transmit messages whose cycle has come; ``value(name)`` gives values."""
        out = []
        for fid, tx in self._tx.items():
            if t_s + 1e-9 < tx.next_t:
                continue
            tx.next_t = max(tx.next_t + tx.period_s, t_s)  # keep the grid, do not burst
            data: dict[str, float] = {s.name: 0 for s in tx.msg.signals}
            for name, sig in self._tx_signals[fid]:
                v = value(name)
                lo, hi = sig.minimum, sig.maximum
                if lo is not None:
                    v = max(lo, v)
                if hi is not None:
                    v = min(hi, v)
                data[sig.name] = v
            has_counter, has_crc = self._protected(tx.msg)
            if has_counter:
                data[self.counter_signal] = tx.counter
                tx.counter = (tx.counter + 1) % 16
            payload = bytes(tx.msg.encode(data, strict=False))
            if has_crc:
                data[self.checksum_signal] = crc8(payload, fid)
                payload = bytes(tx.msg.encode(data, strict=False))
            self.counters.tx += 1
            out.append((fid, payload))
        return out


def encode_command(
    matrix: CanMatrix, message: str, signals: dict[str, float], counter: int
) -> bytes:
    """Encode a protected receive message as an automation would (tests, benchmarks)."""
    msg = matrix.db.get_message_by_name(message)
    data = {s.name: 0.0 for s in msg.signals} | signals
    data[matrix.counter_signal] = counter % 16
    data[matrix.checksum_signal] = 0
    payload = bytes(msg.encode(data, strict=False))
    data[matrix.checksum_signal] = crc8(payload, msg.frame_id)
    return bytes(msg.encode(data, strict=False))
