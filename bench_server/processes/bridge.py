"""The split mode, cycle side: the station's cycle here, the endpoints in a child process.

Between the two processes (``runtime.processes = "split"``):

* the process image's values in shared memory (:class:`~bench_server.runtime.seqlock.Seqlock`),
  written once per cycle, read by the fieldbus servers without blocking the cycle;
* a Unix ``SOCK_SEQPACKET`` socket pair (one message per send, both ways, each way bounded by
  its socket buffer, :data:`QUEUE_BYTES`), pickled tuples on it:

  - down, from the cycle: ``("tx", k, frames, answers, routed)`` the moment the due CAN
    frames are encoded and the UDS requests that came answered (``routed``: the answers to
    other channels than CAN, ``(channel, response)``) (the endpoint process sends them at
    once, as a single process would in its drain), then ``("out", k, ...)`` after the step (see
    :meth:`CycleBridge.work`, replies to requests in it);
  - up, from the endpoints: ``("in", commands)`` batches drained just before each deadline,
    control requests, ``ready``, ``failed`` and ``final``.

A socket pair, not ZeroMQ ``ipc://``: one system call a message and no I/O thread competing
with the cycle for the CPU (a send cost 6.8 us against ZeroMQ's 10.5 us, and a message there
and back 6.2 us against 43 us; docs/timing.md).  The cycle never waits for the endpoints: it
takes what has arrived without blocking, and a message it cannot hand over (no endpoint
process, or its queue full) is dropped and counted (``dropped``).  An endpoint process that
dies is started again while the cycle runs on; its restarts are counted and reported.
"""

from __future__ import annotations

import contextlib
import pickle
import select
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import ConfigError
from bench_server.plant.ports import input_values as astuple_inputs
from bench_server.plant.ports import output_values
from bench_server.processes.mirror import signals_of
from bench_server.runtime.seqlock import Seqlock

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.station import Station

#: most messages taken from the endpoints in one cycle (the rest wait for the next)
MAX_IN_PER_CYCLE = 1000
#: bytes queued each way before a message is dropped (some 2 s of the cycle's messages)
QUEUE_BYTES = 4 * 1024 * 1024
#: the largest message (a status reply with every counter is some 10 kB)
MAX_MESSAGE = 1024 * 1024
#: longest wait for the endpoint process to open every endpoint: ~1 s on a PC, but a TCG guest
#: on a loaded 2-core host once took over 60 s (its imports alone run 20-40x slower there)
READY_TIMEOUT_S = 180.0


@dataclass
class IpcCounters:
    """What crossed between the processes."""

    sent: int = 0
    dropped: int = 0
    received: int = 0
    commands: int = 0
    restarts: int = 0
    exits: list[str] = field(default_factory=list)


class CycleBridge:
    """The cycle process' end: the sockets, the image block and the endpoint process.

    :param station: the station the cycle steps.
    :param cfg: the run's configuration (the endpoint process builds its endpoints from it).
    :param config_path: where it came from (relative files are found from there).
    :param timing_log: the run's timing log (the event log goes beside it).
    :param cycle_cpus: the CPUs the cycle will be pinned to (the endpoints keep off them).
    """

    def __init__(
        self, station: Station, cfg: BenchConfig, config_path: str | None,
        timing_log: str | None, cycle_cpus: tuple[int, ...] = (),
    ) -> None:  # fmt: skip
        """Make the socket pair and the image block; no endpoint process yet."""
        self.station = station
        self.cfg, self.config_path, self.timing_log = cfg, config_path, timing_log
        self.cycle_cpus = cycle_cpus
        self.counters = IpcCounters()
        self.sock, self.peer = channel()
        image = station.image
        self.names: list[str] = list(image._names) if image is not None else []
        self.block = Seqlock(len(self.names)) if image is not None else None
        self.proc: Any = None
        self.grid: tuple[int, int] | None = None  # (cycle 0's deadline ns, period ns)
        self.stop_requested = False
        self.final: dict[str, Any] | None = None
        self.failure: str | None = None
        self.options: dict[str, Any] = {}
        self.endpoints: dict[str, str] = {}
        self._uds: list[bytes] = []
        self._routed: list[tuple[str, bytes]] = []
        self._replies: list[tuple[int, bool, Any]] = []
        self._starting: threading.Thread | None = None
        self._closing = False
        self._ready = False  # nothing goes down before the endpoint process said ready

    # -- the endpoint process ----------------------------------------------------------
    def spec(self) -> dict[str, Any]:
        """Return what the endpoint process is started with."""
        return {
            "cfg": self.cfg, "config_path": self.config_path, "timing_log": self.timing_log,
            "fd": self.peer.fileno(),
            "block": self.block.fd if self.block is not None else None, "names": self.names,
            "restart": self.counters.restarts, "grid": self.grid, "cycle_cpus": self.cycle_cpus,
        }  # fmt: skip

    def _spawn(self) -> None:
        """Start ``python -m bench_server.processes.worker`` with the spec on its stdin.

        A fresh interpreter, not ``multiprocessing``: its ``spawn`` imports the caller's main
        module again, which a script without a ``__main__`` guard cannot take.
        """
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server.processes.worker"], stdin=subprocess.PIPE,
            pass_fds=(self.peer.fileno(), *(() if self.block is None else (self.block.fd,))),
        )  # fmt: skip
        assert proc.stdin is not None
        with proc.stdin:
            proc.stdin.write(pickle.dumps(self.spec(), protocol=5))
        self.proc = proc
        self.peer.close()  # the child's now: its end closes when the child ends

    def start(self) -> dict[str, str]:
        """Start the endpoint process and wait until every endpoint is open.

        :raises ConfigError: what the endpoint process could not open (field and reason).
        """
        self._spawn()
        end = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < end:
            if select.select([self.sock], [], [], 0.1)[0]:
                raw = self.sock.recv(MAX_MESSAGE)
                if not raw:
                    continue  # the child ended: its exit code is asked next
                msg = pickle.loads(raw)
                if msg[0] == "ready":
                    self.options, self.endpoints = msg[1], msg[2]
                    self._ready = True
                    return self.endpoints
                if msg[0] == "failed":
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        self.proc.wait(5.0)
                    raise ConfigError(*msg[1])
            elif self.proc.poll() is not None:
                raise ConfigError(
                    "configuration", "runtime.processes",
                    f"the endpoint process ended at start (exit code {self.proc.returncode})",
                )  # fmt: skip
        raise ConfigError(
            "configuration", "runtime.processes",
            f"the endpoint process did not open its endpoints within {READY_TIMEOUT_S:.0f} s",
        )  # fmt: skip

    def started(self, deadline0_ns: int, period_ns: int) -> None:
        """Tell the endpoint process the cycle's grid (its drains run just before each deadline).

        Cycle ``k`` is due at ``deadline0_ns + k * period_ns``.
        """
        self.grid = (deadline0_ns, period_ns)
        self._send(("grid", deadline0_ns, period_ns))

    def watch(self) -> None:
        """Start a dead endpoint process again (from the cycle; the start runs in a thread)."""
        p = self.proc
        if self._starting is not None and not self._starting.is_alive():
            self._starting = None
        if self._closing or p is None or self._starting is not None or p.poll() is None:
            return
        code = p.returncode
        why = f"exit code {code}" if code >= 0 else f"signal {-code}"
        self.counters.restarts += 1
        self.counters.exits.append(why)
        print(
            f"bench-server: the endpoint process ended ({why}); starting it again "
            f"(restart {self.counters.restarts}); the cycle runs on",
            file=sys.stderr,
        )
        self.sock.close()
        self.sock, self.peer = channel()  # the old pair went with the dead process
        self._ready = False
        self._starting = threading.Thread(target=self._spawn, name="endpoint-restart")
        self._starting.start()

    # -- one cycle -------------------------------------------------------------------------
    def _send(self, msg: tuple[Any, ...]) -> None:
        if not self._ready:  # a restarting endpoint process: no backlog of old cycles
            self.counters.dropped += 1
            return
        try:
            self.sock.send(pickle.dumps(msg, protocol=5))
        except OSError:  # full (BlockingIOError), or no endpoint process (a broken pipe)
            self.counters.dropped += 1
        else:
            self.counters.sent += 1

    def take(self) -> None:
        """Apply what the endpoints sent, in order (never waits)."""
        st = self.station
        for _ in range(MAX_IN_PER_CYCLE):
            try:
                raw = self.sock.recv(MAX_MESSAGE)
            except OSError:  # nothing waiting (BlockingIOError), or the peer is gone
                return
            if not raw:  # the endpoint process ended: watch() starts it again
                return
            self.counters.received += 1
            msg = pickle.loads(raw)
            kind = msg[0]
            if kind == "in":
                self.counters.commands += len(msg[1])
                for cmd in msg[1]:
                    self._command(st, cmd)
            elif kind == "req":
                self._request(msg[1], msg[2])
            elif kind == "stop":
                self.stop_requested = True
            elif kind == "final":
                self.final = msg[1]
            elif kind == "ready":  # a restarted endpoint process is up
                self.endpoints = msg[2]
                self._ready = True
                if self.grid is not None:
                    self._send(("grid", *self.grid))
            elif kind == "failed":
                self.failure = f"the endpoint process failed: {msg[1][2]}"

    def _command(self, st: Station, cmd: tuple[Any, ...]) -> None:
        op = cmd[0]
        if op == "w":
            st.write(cmd[1], cmd[2], cmd[3])
        elif op == "rx":
            st.receive(cmd[1], cmd[2], cmd[3])
        elif op == "uds" and len(cmd) > 2:  # another channel than CAN: a DoIP tester
            self._routed.extend((cmd[2], r) for r in st.uds_request(cmd[1], cmd[2]))
        elif op == "uds":
            self._uds.extend(st.uds_request(cmd[1]))

    def _request(self, rid: int, req: Any) -> None:
        """Apply a control request (None: only the status); the reply goes with ``out``."""
        try:
            if req is not None:
                self.station.apply(req)
        except ValueError as err:
            self._replies.append((rid, False, str(err)))
        else:
            self._replies.append((rid, True, None))  # the status is filled in after the step

    def work(self, k: int, step: Any, status: Any, timing: Any = None) -> None:
        """One cycle: due frames out, commands in, ``step(k)``, outputs out.

        :param step: the cycle's own work (the station's cycle).
        :param status: returns the cycle's part of the ``status`` reply (after the step).
        :param timing: the timing record of the cycle before (telemetry publishes it).
        """
        st = self.station
        frames = st.tx_due()
        self.take()  # answers the UDS requests that came: their responses go with the frames
        answers, self._uds = self._uds, []
        routed, self._routed = self._routed, []
        if frames or answers or routed:
            self._send(("tx", k, frames, answers, routed))
        step(k)
        uds: list[bytes] = []
        while st.uds_out:
            uds.append(st.uds_out.popleft())
        routed = list(st.uds_routed)
        st.uds_routed.clear()
        audit = list(st.audit)
        st.audit.clear()
        if self.block is not None:
            self.block.write(k, st._image_values_now())
        replies, self._replies = self._replies, []
        if replies:
            full = status()
            replies = [(rid, ok, full if ok else err) for rid, ok, err in replies]
        self._send(
            ("out", k, st.t_s, st.paused, None if st.last is None else output_values(st.last),
             audit, uds, signals_of(st), timing,
             st.unknown_frames, replies, routed, astuple_inputs(st.inputs))
        )  # fmt: skip
        if k % 100 == 0:
            self.watch()

    def status(self) -> dict[str, Any]:
        """Return the processes and what crossed between them (``status.processes``)."""
        p = self.proc
        return {
            "mode": "split",
            "endpoint_pid": p.pid if p is not None else None,
            "endpoint_alive": bool(p is not None and p.poll() is None),
            **vars(self.counters),
            "image_snapshots": self.block.written if self.block is not None else 0,
        }

    # -- the end ---------------------------------------------------------------------------
    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the endpoint process (it closes every endpoint, flushing files), then tidy up."""
        self._closing = True
        if self._starting is not None:
            self._starting.join()
        p = self.proc
        if p is not None and p.poll() is None:
            p.terminate()
            end = time.monotonic() + timeout_s
            while p.poll() is None and time.monotonic() < end:
                if select.select([self.sock], [], [], 0.05)[0]:
                    self._final_from(self.sock.recv(MAX_MESSAGE))
            if p.poll() is None:
                print("bench-server: the endpoint process did not stop; killed", file=sys.stderr)
                p.kill()
                p.wait()
        while select.select([self.sock], [], [], 0)[0]:  # what came just before the exit
            raw = self.sock.recv(MAX_MESSAGE)
            if not raw:
                break
            self._final_from(raw)
        self.sock.close()
        self.peer.close()
        if self.block is not None:
            self.block.close()

    def _final_from(self, raw: bytes) -> None:
        with contextlib.suppress(Exception):  # a torn message of a killed process
            msg = pickle.loads(raw)
            if msg[0] == "final":
                self.final = msg[1]


def channel() -> tuple[socket.socket, socket.socket]:
    """Return a non-blocking ``SOCK_SEQPACKET`` pair, each way bounded by :data:`QUEUE_BYTES`."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, QUEUE_BYTES)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, QUEUE_BYTES)
    return a, b
