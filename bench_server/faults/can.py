"""CAN and UDS impairments on the bench's bus node (sans-I/O: frames in, frames out).

:class:`CanImpairer` stands between the bench's CAN node and the bus.  Every frame the bench
sends (``to_client``: the TCU's cyclic frames and its ISO-TP frames) and every frame it
receives (``to_bench``: the automation's command frames and UDS requests) passes
:meth:`CanImpairer.frame`, which applies the active ``can`` faults that match the frame's id,
in the order of the schedule:

============== ================================================================
kind           what happens to a matching frame
============== ================================================================
drop           lost (with ``probability``, or in Gilbert-Elliott bursts)
delay          held back by ``delay_ms`` + jitter (frames of one id stay in order)
duplicate      sent / received twice
corrupt_crc    the E2E checksum field inverted (frames without one: unchanged)
freeze_counter the alive counter kept at its value when the fault started
skip_counter   the alive counter advanced by one more (a gap), checksum made valid
wrong_dlc      cut (or zero-padded) to ``dlc`` bytes
bus_off        every frame, both ways (the bench's node is off the bus)
babble         another node sends ``babble_id`` frames at ``load`` of ``bitrate``
============== ================================================================

A frame changed by the counter kinds gets a valid checksum, so that only the counter is
wrong.  :class:`UdsImpairer` does the same for whole UDS requests and responses (``uds``
faults ``delay`` and ``loss``), above ISO-TP.
"""

from __future__ import annotations

import collections
from typing import TYPE_CHECKING, Any

from bench_server.io.can_e2e import read_field, write_field

if TYPE_CHECKING:
    from bench_server.faults.layer import FaultLayer, Impairment
    from bench_server.io.can_e2e import E2E

#: bits of one 8-byte standard data frame on the wire, stuff bits included (worst case ~135)
BITS_PER_FRAME = 125
COUNTER_MODULO = 16


class Protection:
    """The E2E checksum and alive-counter fields of one frame id."""

    def __init__(self, e2e: E2E | None, counter_bits: tuple[int, ...]) -> None:
        """Keep the fields."""
        self.e2e = e2e
        self.counter_bits = counter_bits

    def with_counter(self, data: bytes, frame_id: int, value: int) -> bytes:
        """Return ``data`` with its alive counter set to ``value`` and a valid checksum."""
        if not self.counter_bits or len(data) * 8 <= max(self.counter_bits):
            return data
        out = write_field(data, self.counter_bits, value % COUNTER_MODULO)
        e2e = self.e2e
        return e2e.protect(out, frame_id) if e2e is not None and e2e.checked else out

    def counter(self, data: bytes) -> int | None:
        """Return the alive counter in ``data`` (None: none)."""
        if not self.counter_bits or len(data) * 8 <= max(self.counter_bits):
            return None
        return read_field(data, self.counter_bits)

    def corrupted(self, data: bytes) -> bytes:
        """Return ``data`` with its checksum field inverted."""
        e2e = self.e2e
        if e2e is None or not e2e.checked or len(data) * 8 <= max(e2e.crc_bits):
            return data
        bad = read_field(data, e2e.crc_bits) ^ ((1 << len(e2e.crc_bits)) - 1)
        return write_field(data, e2e.crc_bits, bad)


class CanImpairer:
    """The ``can`` faults on one bus node.

    :param layer: the run's fault layer.
    :param protection: frame id -> its checksum and counter fields (from the DBC).
    :param half_period_ns: half a cycle: frames due within it are released in this cycle.

    Times are those of the cycle's deadline grid (:attr:`stamp_ns`, set by the endpoint each
    cycle): a frame taken in or sent in cycle k and delayed by d goes on in the cycle nearest
    to k + d, so a CAN delay is a whole number of cycles, not shortened by a late wake-up.
    """

    def __init__(
        self, layer: FaultLayer, protection: dict[int, Protection], half_period_ns: int
    ) -> None:
        """Prepare empty queues."""
        self.layer = layer
        self.protection = protection
        self.half_ns = half_period_ns
        self.held: dict[str, collections.deque[tuple[int, int, bytes, Any]]] = {
            "to_client": collections.deque(),
            "to_bench": collections.deque(),
        }
        self._last: dict[tuple[str, int], int] = {}  # (direction, id) -> last release
        self.counters = {"dropped": 0, "delayed": 0, "duplicated": 0, "corrupted": 0,
                         "counter_frozen": 0, "counter_skipped": 0, "wrong_dlc": 0,
                         "babbled": 0}  # fmt: skip
        self._babble_acc = 0.0
        self._babble_counter = 0
        #: the deadline of the cycle in progress (monotonic ns): the time stamp of frames
        self.stamp_ns = 0

    @property
    def active(self) -> tuple[Impairment, ...]:
        """The active ``can`` faults."""
        return self.layer.active("can")

    def bus_off(self) -> bool:
        """Whether the node is off the bus now."""
        return any(i.kind == "bus_off" for i in self.layer.active("can"))

    def frame(
        self,
        direction: str,
        frame_id: int,
        data: bytes,
        now_ns: int | None = None,
        tag: Any = None,
    ) -> list[tuple[int, bytes, Any]]:
        """Apply the active faults to one frame; return what passes now.

        A delayed frame is kept and comes out of :meth:`release`; ``tag`` goes with it (the
        received message, for its other attributes).  ``now_ns`` defaults to :attr:`stamp_ns`.
        """
        now_ns = self.stamp_ns if now_ns is None else now_ns
        release = now_ns
        copies = 1
        c = self.counters
        for imp in self.layer.active("can"):
            if not imp.acts(direction, frame_id):
                continue
            k = imp.kind
            if k == "bus_off":
                c["dropped"] += 1
                imp.hits += 1
                return []
            if k == "drop":
                if imp.hit():
                    c["dropped"] += 1
                    return []
            elif k == "delay":
                release += imp.delay_ns()
                c["delayed"] += 1
            elif k == "duplicate":
                if imp.hit():
                    copies = 2
                    c["duplicated"] += 1
            elif k in ("corrupt_crc", "freeze_counter", "skip_counter", "wrong_dlc"):
                data = self._alter(imp, direction, frame_id, data)
        out = [(frame_id, data, tag)] * copies
        key = (direction, frame_id)
        last = self._last.get(key, 0)
        if release == now_ns and last <= now_ns:
            return out
        release = max(release, last)  # frames of one id stay in order
        self._last[key] = release
        for f in out:
            self.held[direction].append((release, *f))
        return []

    def _alter(self, imp: Impairment, direction: str, frame_id: int, data: bytes) -> bytes:
        k = imp.kind
        if not imp.hit():
            return data
        c = self.counters
        if k == "wrong_dlc":
            c["wrong_dlc"] += 1
            n = imp.spec.dlc
            return data[:n] if len(data) >= n else data + bytes(n - len(data))
        prot = self.protection.get(frame_id)
        if prot is None:
            return data
        if k == "corrupt_crc":
            c["corrupted"] += 1
            return prot.corrupted(data)
        cnt = prot.counter(data)
        if cnt is None:
            return data
        if k == "freeze_counter":
            frozen = imp.memo.setdefault((direction, frame_id), cnt)
            c["counter_frozen"] += 1
            return prot.with_counter(data, frame_id, frozen)
        skip = imp.memo.get((direction, frame_id), 0) + 1  # every hit adds one more step
        imp.memo[(direction, frame_id)] = skip
        c["counter_skipped"] += 1
        return prot.with_counter(data, frame_id, cnt + skip)

    def release(self, direction: str, until_ns: int) -> list[tuple[int, bytes, Any]]:
        """Return the held frames of ``direction`` due by ``until_ns``, in order."""
        q = self.held[direction]
        if not q:
            return []
        until = until_ns
        out = []
        keep: collections.deque[tuple[int, int, bytes, Any]] = collections.deque()
        for item in q:  # per-id order holds; ids may overtake each other
            if item[0] <= until:
                out.append(item[1:])
            else:
                keep.append(item)
        self.held[direction] = keep
        if self.bus_off():
            self.counters["dropped"] += len(out)
            return []
        return out

    def babble(self, cycle_s: float) -> list[tuple[int, bytes]]:
        """Return the babbling node's frames of this cycle (none without ``babble``)."""
        imps = [i for i in self.layer.active("can") if i.kind == "babble"]
        if not imps:
            self._babble_acc = 0.0
            return []
        out = []
        for imp in imps:
            s = imp.spec
            self._babble_acc += s.load * s.bitrate / BITS_PER_FRAME * cycle_s
            n = int(self._babble_acc)
            self._babble_acc -= n
            for _ in range(n):
                self._babble_counter += 1
                out.append((s.babble_id, self._babble_counter.to_bytes(8, "little")))
            imp.hits += n
        self.counters["babbled"] += len(out)
        return out


class UdsImpairer:
    """The ``uds`` faults: whole requests (``to_bench``) and responses (``to_client``)."""

    def __init__(self, layer: FaultLayer, half_period_ns: int) -> None:
        """Prepare empty queues."""
        self.layer = layer
        self.half_ns = half_period_ns
        self.held: dict[str, collections.deque[tuple[int, bytes]]] = {
            "to_client": collections.deque(),
            "to_bench": collections.deque(),
        }
        self.counters = {"lost": 0, "delayed": 0}

    def payload(self, direction: str, data: bytes, now_ns: int) -> list[bytes]:
        """Apply the active faults to one payload; return what passes now."""
        imps = self.layer.active("uds")
        q = self.held[direction]
        if not imps and not q:
            return [data]
        release = now_ns
        for imp in imps:
            if not imp.acts(direction):
                continue
            if imp.kind == "loss" and imp.hit():
                self.counters["lost"] += 1
                return []
            if imp.kind == "delay":
                release += imp.delay_ns()
                self.counters["delayed"] += 1
        if release == now_ns and not q:
            return [data]
        release = max(release, q[-1][0]) if q else release
        q.append((release, data))
        return []

    def release(self, direction: str, until_ns: int) -> list[bytes]:
        """Return the held payloads of ``direction`` due by ``until_ns``, in order."""
        q = self.held[direction]
        out = []
        while q and q[0][0] <= until_ns:
            out.append(q.popleft()[1])
        return out
