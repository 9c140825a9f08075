"""The communication matrix: DBC frames <-> named TCU values (cantools, in io/ only).

The mapping between DBC signals and the TCU's values is configuration (``[can.matrix]``), so a
user's own DBC works without code changes.  Per message, when it has the configured counter and
checksum signals (``Alive``, ``Checksum`` by default):

* **checksum**: a profile per message (:mod:`bench_server.io.can_e2e`), by default
  CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the payload bytes as received with
  the checksum field zeroed in place, followed by the CAN id as two big-endian bytes;
* **alive counter**: 4-bit, +1 per frame mod 16; a repeat is refused, a step of up to
  ``max_delta_counter`` accepted (lost frames counted), a larger one refused;
* **DLC** must equal the DBC length.

Rejected frames are counted by reason.  A received message is *fresh* for
``timeout_cycles`` x its ``GenMsgCycleTime``; the command is valid only while every mapped
receive message is fresh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cantools

from bench_server.io.can_e2e import (
    COUNTER_MODULO,
    E2E,
    E2ESettings,
    MatrixError,
    Profile,
    crc8_sae_j1850,
    field_bits,
    resolve,
)
from bench_server.io.can_pack import CantoolsPacker, Packer, compile_packer

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping
    from pathlib import Path

    import can


__all__ = ["CanMatrix", "MatrixCounters", "MatrixError", "crc8", "encode_command"]


def crc8(data: bytes, frame_id: int) -> int:
    """CRC-8/SAE-J1850 over ``data`` and the id (big-endian, 2 bytes)."""
    return crc8_sae_j1850(data + (frame_id & 0xFFFF).to_bytes(2, "big"))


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
    packer: Packer
    signals: list[tuple[str, Any]]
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
    lost_frames: int = 0
    wrong_sequence: int = 0
    decode_errors: int = 0
    tx: int = 0


class CanMatrix:
    """Decoder of the receive messages and scheduler/encoder of the transmit messages.

    :param dbc_path: the DBC file.
    :param rx_map: TCU input name -> ``"Message.Signal"``.
    :param tx_map: TCU output name -> ``"Message.Signal"``.
    :param counter_signal: alive-counter signal name in protected messages.
    :param checksum_signal: checksum signal name in protected messages.
    :param use_checksum: check and fill checksums (profile ``crc8_sae_j1850``) by default.
    :param timeout_cycles: freshness of a received message in cycle times.
    :param max_delta_counter: default largest accepted alive-counter step (15 = any but 0).
    :param e2e: message name -> its own profile, data id, counter step.
    :raises MatrixError: unreadable DBC, unknown message or signal, message without cycle time,
        unusable E2E settings.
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
        max_delta_counter: int = COUNTER_MODULO - 1,
        e2e: Mapping[str, E2ESettings] | None = None,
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
        self.max_delta_counter = max_delta_counter
        self._e2e_settings = dict(e2e or {})
        for name in self._e2e_settings:
            if name not in {m.name for m in db.messages}:
                raise MatrixError(f"e2e: no message {name!r} in the DBC")
        self._e2e: dict[int, E2E] = {}
        self.rx_map = {k: self._resolve(k, v) for k, v in rx_map.items()}
        self.tx_map = {k: self._resolve(k, v) for k, v in tx_map.items()}
        self._rx: dict[int, _Rx] = {}
        for msg, _sig in self.rx_map.values():
            self._rx.setdefault(msg.frame_id, _Rx(msg, self._period(msg)))
            self.e2e(msg)
        tx_signals: dict[int, list[tuple[str, Any]]] = {}
        for name, (msg, sig) in self.tx_map.items():
            tx_signals.setdefault(msg.frame_id, []).append((name, sig))
        self._tx: dict[int, _Tx] = {}
        for msg, _sig in self.tx_map.values():
            if msg.frame_id in self._tx:
                continue
            counter = self.counter_signal if self._has_counter(msg) else None
            signals = tx_signals[msg.frame_id]
            packer = compile_packer(msg, signals, counter, COUNTER_MODULO)
            self._tx[msg.frame_id] = _Tx(msg, self._period(msg), packer, signals)
            self.e2e(msg)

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

    def e2e(self, msg: Any) -> E2E:
        """Return the resolved protection of DBC message ``msg``.

        :raises MatrixError: unusable settings for it.
        """
        got = self._e2e.get(msg.frame_id)
        if got is None:
            sig = next((s for s in msg.signals if s.name == self.checksum_signal), None)
            field = None if sig is None else (sig.start, sig.length, sig.byte_order)
            default: Profile = "crc8_sae_j1850" if self.use_checksum else "none"
            settings = self._e2e_settings.get(msg.name, E2ESettings())
            got = resolve(msg.name, field, settings, default, self.max_delta_counter)
            self._e2e[msg.frame_id] = got
        return got

    def protection(self) -> dict[int, tuple[E2E | None, tuple[int, ...]]]:
        """Every DBC message's checksum protection and alive-counter bits, by frame id."""
        out: dict[int, tuple[E2E | None, tuple[int, ...]]] = {}
        for msg in self.db.messages:
            try:
                e2e: E2E | None = self.e2e(msg)
            except MatrixError:
                e2e = None
            sig = next((s for s in msg.signals if s.name == self.counter_signal), None)
            bits = field_bits(sig.start, sig.length, sig.byte_order) if sig is not None else ()
            out[msg.frame_id] = (e2e, bits)
        return out

    @property
    def packers(self) -> dict[str, Packer]:
        """The encoder of each transmit message, by message name."""
        return {tx.msg.name: tx.packer for tx in self._tx.values()}

    def use_cantools(self) -> None:
        """Encode every transmit message with cantools from now on (benchmarks, comparisons)."""
        for tx in self._tx.values():
            tx.packer = CantoolsPacker(tx.msg, tx.signals, tx.packer.counter_signal)

    def _has_counter(self, msg: Any) -> bool:
        return any(s.name == self.counter_signal for s in msg.signals)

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
        e2e = self.e2e(rx.msg)
        if e2e.checked and not e2e.verify(data, can_id):  # over the bytes as received
            c.bad_checksum += 1
            return False
        if self._has_counter(rx.msg) and not self._counter_ok(rx, int(values[self.counter_signal])):
            return False
        rx.values = {k: float(v) for k, v in values.items()}
        rx.last_t = t_s
        c.rx_ok += 1
        return True

    def _counter_ok(self, rx: _Rx, cnt: int) -> bool:
        """Apply the alive-counter rule (module docstring of :mod:`can_e2e`) to ``cnt``."""
        c = self.counters
        last, rx.last_counter = rx.last_counter, cnt
        if last is None:
            return True
        delta = (cnt - last) % COUNTER_MODULO
        if delta == 0:
            c.stale_counter += 1
            return False
        if delta > self.e2e(rx.msg).max_delta_counter:
            c.wrong_sequence += 1  # refused; cnt is the new reference (re-synchronisation)
            return False
        if delta > 1:
            c.counter_jumps += 1  # frames were lost; the value itself is good
            c.lost_frames += delta - 1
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
        """Encode the transmit messages whose cycle has come; ``value(name)`` gives values.

        Each message is packed by the packer chosen for it at start-up
        (:func:`~bench_server.io.can_pack.compile_packer`), then E2E-protected.
        """
        out = []
        for fid, tx in self._tx.items():
            if t_s + 1e-9 < tx.next_t:
                continue
            tx.next_t = max(tx.next_t + tx.period_s, t_s)  # keep the grid, do not burst
            packer = tx.packer
            payload = packer.pack(value, tx.counter)
            if packer.counter_signal is not None:
                tx.counter = (tx.counter + 1) % COUNTER_MODULO
            e2e = self.e2e(tx.msg)
            if e2e.checked:
                payload = e2e.protect(payload, fid)
            self.counters.tx += 1
            out.append((fid, payload))
        return out


def encode_command(
    matrix: CanMatrix, message: str, signals: dict[str, float], counter: int
) -> bytes:
    """Encode a protected receive message as an automation would (tests, benchmarks)."""
    msg = matrix.db.get_message_by_name(message)
    data = {s.name: 0.0 for s in msg.signals} | signals
    data[matrix.counter_signal] = counter % COUNTER_MODULO
    data[matrix.checksum_signal] = 0
    payload = bytes(msg.encode(data, strict=False))
    e2e = matrix.e2e(msg)
    return e2e.protect(payload, msg.frame_id) if e2e.checked else payload
