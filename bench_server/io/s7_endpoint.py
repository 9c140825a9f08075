"""S7 server (python-snap7's pure-Python server, pinned) over the same process image.

The bench PLC's tags at S7 addresses (:mod:`bench_server.core.s7map`: DB1 commands, DB2 actual
values, DB3 status and faults by default), served over ISO-on-TCP (RFC 1006) as a Siemens
CPU serves PUT/GET.  python-snap7 does the connection (TPKT, COTP, the PDU negotiation) and
every function but two: the read and write jobs (0x04, 0x05) are answered here
(:mod:`bench_server.io.s7_pdu`), because the library applies a write before it checks it (an
over-long write stores the part that fits), has no working write hook, and reads and writes a
BIT item as its whole byte.  Here a write is checked against the tag map first; its
``(tag, value)`` pairs wait for the cycle, which applies them at its boundary (the cycle stays
the single writer of the PLC's state) and publishes its values; the first request after that
encodes the blocks.  What a client sees:

* a read of a served block: the values of the last completed cycle (all blocks of one read
  from the same cycle), return code FF;
* a write to a writable tag, in range: FF; the value reads back at once (laid over the
  cycle's values until a cycle shows it) and reaches the PLC at the next cycle boundary;
* a write to a read-only block, to a byte or bit no tag owns, or of a value out of the tag's
  range: 03 (object access not allowed), nothing applied;
* a write that splits a tag, or whose data length does not match its items: 07;
* an address past a block's end: 05; a block (or area) the bench does not serve: 0A; a
  timer, counter or unknown transport size: 06; a job whose lengths do not add up: the
  header error 85 00.

Every refused item is counted by its code and the last ones kept for ``status``.  The
library sets ``SO_REUSEPORT``, which would let a second server share the port silently and
split the clients between the two; the listening socket is bound here without it, so a port
in use stops the start with a clear error.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import socket
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from snap7.server import CPUState, Server, ServerState
from snap7.type import SrvArea

from bench_server.core.s7map import ACCESS_DENIED, NOT_AVAILABLE, S7Map
from bench_server.io import s7_pdu as pdu
from bench_server.io.endpoint import FieldbusKind, cannot_listen
from bench_server.io.impair_tcp import ImpairedListener, layer_of, put_in_front

if TYPE_CHECKING:
    from bench_server.core.image import ProcessImage
    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station

log = logging.getLogger(__name__)
#: a write taken is laid over the blocks until a cycle shows it, for at most this many cycles
OVERLAY_CYCLES = 100
CAP_NET_BIND_SERVICE = 10  # linux/capability.h


class _Server(Server):
    """python-snap7's server with the read and write jobs answered by the endpoint."""

    def __init__(self, endpoint: S7Endpoint, max_clients: int) -> None:
        super().__init__(log=False, max_clients=max_clients)
        self.ep = endpoint
        self.sockets: set[socket.socket] = set()

    def start(self, tcp_port: int = 102) -> int:
        """Listen without ``SO_REUSEPORT`` (raises ``OSError`` for a port in use)."""
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, tcp_port))
            sock.listen(128)
        except OSError:
            sock.close()
            raise
        self.server_socket, self.port = sock, sock.getsockname()[1]
        self.running, self.state, self.cpu_state = True, ServerState.RUNNING, CPUState.RUN
        self.server_thread = threading.Thread(target=self._server_loop, daemon=True, name="s7")
        self.server_thread.start()
        return 0

    def _handle_client(self, client_socket: socket.socket, address: tuple[str, int]) -> None:
        self.sockets.add(client_socket)
        try:
            super()._handle_client(client_socket, address)
        finally:
            self.sockets.discard(client_socket)

    def _process_request(self, request_data: bytes, client_address: Any) -> bytes | None:
        j = pdu.job(request_data)
        if j is None:
            answer: bytes | None = super()._process_request(request_data, client_address)
            return answer
        return self.ep.answer(*j)

    def stop(self) -> int:
        """End every connection at once, then let the library stop and join its threads."""
        for s in list(self.sockets):
            with contextlib.suppress(OSError):  # already gone
                s.shutdown(socket.SHUT_RDWR)
        rc: int = super().stop()
        return rc


class S7Endpoint:
    """The bench PLC's S7 server over a :class:`~bench_server.core.image.ProcessImage`.

    :param image: the process image (its tags' ``s7`` addresses, or the default layout).
    :param host: bind address (loopback by default).
    :param port: TCP port (0: any free port).
    :param max_clients: connections served at once.
    """

    def __init__(
        self, image: ProcessImage, host: str = "127.0.0.1", port: int = 102,
        max_clients: int = 256,
    ) -> None:  # fmt: skip
        """Build the blocks; the socket opens in :meth:`start`."""
        for name in ("snap7", "snap7.server"):
            logging.getLogger(name).setLevel(logging.CRITICAL)  # we report what matters
        self.image, self.host, self.port = image, host, port
        self.map = S7Map(list(image.tags.values()))
        self.blocks = {db: bytearray(n) for db, n in self.map.sizes.items()}
        self.lock = threading.Lock()  # one cycle's blocks, whole, against every request
        self.inbox: collections.deque[tuple[str, float]] = collections.deque(maxlen=10_000)
        self.reads = self.writes = self.malformed = self.publishes = 0
        self._values: dict[str, float] | None = None
        self._encoded = -1  # the publication the blocks hold
        self._pending: dict[str, float] = {}  # writes taken, not yet drained
        self._taken: dict[str, tuple[float, int]] = {}  # drained, not yet seen: (value, cycles)
        self.refused: collections.Counter[int] = collections.Counter()
        self.last_refused: collections.deque[str] = collections.deque(maxlen=8)
        self.server = _Server(self, max_clients)
        self.server.host = host
        for db, block in self.blocks.items():
            self.server.register_area(SrvArea.DB, db, block)
        self.publish(image.values())

    async def start(self) -> None:
        """Listen (raises ``OSError`` if the address cannot be bound)."""
        self.server.start(self.port)
        self.port = self.server.port

    def publish(self, values: dict[str, float]) -> None:
        """Cycle side: this cycle's values; the first request after it encodes the blocks.

        A write taken stops being laid over the blocks once a cycle's values show it (the
        cycle that applied it), or after :data:`OVERLAY_CYCLES` cycles that do not.
        """
        self._values = values  # first the values, then their number (read in that order back)
        if self._taken:  # a new dict each time: a client thread may be reading the old one
            same = self.map.same
            self._taken = {
                n: (v, left - 1) for n, (v, left) in self._taken.items()
                if left > 1 and not same(n, values[n], v)
            }  # fmt: skip
        self.publishes += 1

    def _fresh(self) -> None:
        """Client side, under the lock: the blocks of the values last published.

        Writes taken but not yet published are laid over them, as a CPU's data block holds a
        write at once: a client's read-modify-write of a byte of command bits right after
        another write sees that write, and does not undo it.
        """
        n = self.publishes
        values = self._values  # at least as new as publication n
        taken, pending = self._taken, self._pending
        over = {n: v for n, (v, _) in taken.items()} | pending if taken or pending else None
        if values is None or (n == self._encoded and over is None):
            return
        for db, data in self.map.encode(values if over is None else values | over).items():
            block = self.blocks[db]
            if block != data:
                block[:] = data
        self._encoded = n if over is None else -1

    def answer(self, function: int, ref: int, params: bytes, data: bytes) -> bytes:
        """Answer a client thread's read or write job (the answer's bytes)."""
        its = pdu.items(params)
        if its is None:
            self.malformed += 1
            return pdu.error_answer(ref, pdu.MALFORMED)
        if function == pdu.READ:
            with self.lock:
                self._fresh()
                results = [self._read(it) for it in its]
            self.reads += 1
            return pdu.read_answer(ref, results)
        payloads = pdu.write_data(data, len(its))
        if payloads is None:
            self.malformed += 1
            return pdu.error_answer(ref, pdu.MALFORMED)
        with self.lock:
            self._fresh()
            codes = [self._write(it, p) for it, p in zip(its, payloads, strict=True)]
        return pdu.write_answer(ref, codes)

    def _read(self, it: pdu.Item) -> tuple[int, int, bytes]:
        code = it.problem() or (NOT_AVAILABLE if it.area != pdu.AREA_DB else None)
        block = self.blocks.get(it.db) if code is None else None
        if code is None and block is None:
            code = NOT_AVAILABLE
        n = it.nbytes() or 0
        if code is None and block is not None and it.start + n > len(block):
            code = pdu.OUT_OF_RANGE
        if code is not None or block is None:
            return self._refuse(it, code or NOT_AVAILABLE, "read")
        if it.bit is not None:
            return 0xFF, it.word_len, bytes((block[it.start] >> it.bit & 1,))
        return 0xFF, it.word_len, bytes(block[it.start : it.start + n])

    def _write(self, it: pdu.Item, data: bytes | None) -> int:
        code = it.problem() or (NOT_AVAILABLE if it.area != pdu.AREA_DB else None)
        if code is None and (data is None or len(data) != it.nbytes()):
            code = pdu.INCONSISTENT
        if code is None and data is not None:
            block = self.blocks.get(it.db, b"")
            res = self.map.check_write(it.db, it.start, data, bytes(block), it.bit)
            if isinstance(res, list):
                self.inbox.extend(res)
                self._pending.update(res)
                self.writes += 1
                return 0xFF
            code = res
        return self._refuse(it, code or ACCESS_DENIED, "write")[0]

    def _refuse(self, it: pdu.Item, code: int, what: str) -> tuple[int, int, bytes]:
        self.refused[code] += 1
        bit = f".{it.bit}" if it.bit is not None else ""
        entry = (
            f"{what} DB{it.db}.{it.start}{bit} x{it.count} (size {it.word_len:#04x}): {code:#04x}"
        )
        self.last_refused.append(entry)
        if what == "write":
            log.info("S7 %s refused", entry)
        return code, it.word_len, b""

    def drain(self) -> list[tuple[str, float]]:
        """Cycle side: the accepted writes since the last cycle, in order."""
        with self.lock:
            out = list(self.inbox)
            self.inbox.clear()
            if self._pending:
                self._taken = self._taken | {
                    n: (v, OVERLAY_CYCLES) for n, v in self._pending.items()
                }
                self._pending = {}
        return out

    async def close(self) -> None:
        """Stop serving (idempotent): every connection ends at once."""
        await asyncio.to_thread(self.server.stop)

    def status(self) -> dict[str, Any]:
        """Counters: jobs read, items written, items refused by return code, connections."""
        return {
            "reads": self.reads, "writes": self.writes, "malformed": self.malformed,
            "refused": {f"{c:#04x}": n for c, n in sorted(self.refused.items())},
            "last_refused": list(self.last_refused), "connections": self.server.client_count,
        }  # fmt: skip


def default_port() -> int:
    """102 (ISO-on-TCP's port) where this process may bind it, 1102 otherwise.

    A port below 1024 needs ``CAP_NET_BIND_SERVICE`` (root has it, unless it was dropped)
    or a lower ``net.ipv4.ip_unprivileged_port_start``.
    """
    try:
        unprivileged = int(Path("/proc/sys/net/ipv4/ip_unprivileged_port_start").read_text())
    except (OSError, ValueError):
        unprivileged = 1024
    if unprivileged <= 102:
        return 102
    try:
        status = Path("/proc/self/status").read_text()
        caps = int(
            next(ln for ln in status.splitlines() if ln.startswith("CapEff:")).split()[1], 16
        )
    except (OSError, StopIteration, ValueError):
        caps = 0
    return 102 if caps >> CAP_NET_BIND_SERVICE & 1 else 1102


class S7Kind(FieldbusKind):
    """The ``s7`` endpoint kind: the process image over S7 (ISO-on-TCP)."""

    name = "s7"
    status_path = ("plc", "fieldbus", "S7Endpoint")

    def __init__(self, ctx: EndpointContext) -> None:
        """Build the blocks; the server listens from :meth:`open`."""
        self._cfg = ctx.cfg.s7
        image = ctx.station.image
        assert image is not None
        self.port = self._cfg.port if self._cfg.port is not None else default_port()
        self._faults = layer_of(ctx)
        self.proxy: ImpairedListener | None = None
        host, port = ("127.0.0.1", 0) if self._faults is not None else (self._cfg.host, self.port)
        self.server = S7Endpoint(image, host, port, self._cfg.max_connections)

    async def open(self) -> None:
        """Listen (behind the fault layer's proxy when it is on)."""
        try:
            await self.server.start()
            if self._faults is not None:
                self.proxy = await put_in_front(
                    self._faults, "s7", self._cfg.host, self.port, self.server.port
                )
        except OSError as err:
            where = f"{self._cfg.host}:{self.port}"
            raise cannot_listen("s7.port", "S7 (ISO-on-TCP)", where, err) from err

    async def close(self) -> None:
        """Stop serving."""
        if self.proxy is not None:
            await self.proxy.close()
        await super().close()

    def emit(self, station: Station, k: int) -> None:
        """Publish this cycle's values into the blocks."""
        image = station.image
        if image is not None:
            self.server.publish(image.values())

    def describe(self) -> str:
        """Address, blocks."""
        srv = self.server
        port = self.proxy.port if self.proxy is not None else srv.port
        blocks = ", ".join(
            f"DB{db} {n} B {'rw' if srv.map.writable[db] else 'ro'}"
            for db, n in sorted(srv.map.sizes.items())
        )
        return (
            f"iso-tcp://{self._cfg.host}:{port} (any rack/slot), {blocks}, {len(srv.map.at)} tags"
        )


def make(ctx: EndpointContext) -> S7Kind:
    """Registry factory of the ``s7`` kind."""
    return S7Kind(ctx)
