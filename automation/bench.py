"""The bench as the automation sees it: the PLC over Modbus/TCP, the TCU over CAN and UDS.

Threads, as a plant's automation would run them: a heartbeat writer for the PLC watchdog
(every 100 ms), a cyclic sender of the EOL command frames (every 10 ms, alive counter and
CRC-8/SAE-J1850 over data + id as the DBC says), and python-can's notifier decoding the TCU's
status frames.

Retries, as a real automation makes them, each one counted in :class:`Comms`:

* Modbus/TCP: a request whose connection broke (or that got no answer within the timeout)
  is sent again on a new connection, up to ``[modbus] attempts`` tries, with a doubling
  backoff from ``backoff_s``. Every request of the automation is a read or an absolute write
  (a coil, a set point, the heartbeat's counter), so sending it twice changes nothing.
* UDS: a request whose response did not come (udsoncan's ``TimeoutException``: P2, P2* or
  the overall request timeout) is sent again up to ``[uds] retries`` times, but only if it is
  idempotent (:class:`Uds`); a routine start, security access, IO control, a write or a reset
  is never sent blindly twice.
"""

from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import can
import cantools
import isotp
import udsoncan
from crccheck.crc import Crc8SaeJ1850  # type: ignore[import-untyped]
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusIOException
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import TimeoutException

from automation import doip

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator
    from types import TracebackType

    from automation.plan import Plan

T = TypeVar("T")


class BenchError(RuntimeError):
    """The bench did not answer as expected (a connection or protocol failure)."""


def crc8(data: bytes, frame_id: int) -> int:
    """CRC-8/SAE-J1850 over the frame with its checksum zeroed and the id (2 bytes, BE)."""
    return int(Crc8SaeJ1850.calc(data + (frame_id & 0xFFFF).to_bytes(2, "big")))


COMMS_FIELDS = ("modbus_reconnects", "modbus_retries", "s7_reconnects", "s7_retries",
                "uds_timeouts", "uds_retries")  # fmt: skip


class Comms:
    """Counters of the communication's recoveries over a run (thread-safe).

    * ``modbus_reconnects``: Modbus/TCP connections opened again after one was lost;
    * ``modbus_retries``: Modbus requests sent again (after a lost connection or no answer);
    * ``s7_reconnects``, ``s7_retries``: the same over S7 (``plc = "s7"``);
    * ``uds_timeouts``: UDS requests whose response did not come in time (each attempt);
    * ``uds_retries``: UDS requests sent again after such a timeout.
    """

    def __init__(self) -> None:
        """All counters at zero."""
        self._lock = threading.Lock()
        self._n = dict.fromkeys(COMMS_FIELDS, 0)

    def count(self, name: str) -> None:
        """Add one to a counter."""
        with self._lock:
            self._n[name] += 1

    def snapshot(self) -> dict[str, int]:
        """Return the counters now."""
        with self._lock:
            return dict(self._n)


@dataclass
class PlcActuals:
    """One read of the PLC's actual values."""

    w_in_rad_s: float
    w_out_rad_s: float
    t_in_nm: float
    t_out_nm: float
    status_word: int
    fault_code: int
    mode: int
    pressures_bar: dict[str, float]


class Plc:
    """The bench PLC over Modbus/TCP (the shipped register map), with the heartbeat."""

    COILS: ClassVar[dict[str, int]] = {
        "power_on": 0, "pump_on": 1, "guard_closed": 2, "drives_enable": 3, "estop": 4,
        "reset": 5,
    }  # fmt: skip

    def __init__(self, plan: Plan, comms: Comms | None = None) -> None:
        """Connect; start beating."""
        m = plan.modbus
        self.unit = m.unit_id
        self.elements = plan.elements
        self.attempts, self.backoff_s = m.attempts, m.backoff_s
        self.comms = comms or Comms()
        # retries=0: pymodbus sends nothing again on its own; every retry is ours, counted
        self.client = ModbusTcpClient(m.host, port=m.port, timeout=2.0, retries=0)
        if not self.client.connect():  # type: ignore[no-untyped-call]
            raise BenchError(f"no Modbus/TCP server at {m.host}:{m.port}")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = 0
        self._thread = threading.Thread(target=self._heartbeat, name="heartbeat", daemon=True)
        self._thread.start()

    def _call(self, fn: str, *args: Any, **kw: Any) -> Any:
        """One request; on a lost connection or no answer: reconnect and send it again.

        An exception response (the server answered, and said no) is not retried.
        """
        with self._lock:  # the heartbeat waits while the main thread recovers, and vice versa
            last: Exception | None = None
            for attempt in range(self.attempts):
                if attempt:
                    time.sleep(self.backoff_s * 2 ** (attempt - 1))
                if not self.client.connected:
                    if not self.client.connect():  # type: ignore[no-untyped-call]
                        last = BenchError("cannot reconnect")
                        continue
                    self.comms.count("modbus_reconnects")
                if attempt:
                    self.comms.count("modbus_retries")
                try:
                    r = getattr(self.client, fn)(*args, device_id=self.unit, **kw)
                    break
                except (ConnectionException, ModbusIOException, OSError) as err:
                    self.client.close()  # type: ignore[no-untyped-call]
                    last = err  # (a late answer must not be taken for the next request's)
            else:
                raise BenchError(f"Modbus {fn}{args}: no answer in {self.attempts} tries: {last}")
        if r.isError():
            raise BenchError(f"Modbus {fn}{args}: {r}")
        return r

    def _heartbeat(self) -> None:
        while not self._stop.wait(0.1):
            self._beat = (self._beat + 1) & 0xFFFF
            try:
                self._call("write_register", 0, self._beat)
            except Exception:  # tries again at the next beat
                continue

    def set(self, coil: str, on: bool) -> None:
        """Write one command coil."""
        self._call("write_coil", self.COILS[coil], on)

    def _f32(self, address: int, value: float) -> None:
        hi, lo = struct.unpack(">HH", struct.pack(">f", value))
        self._call("write_registers", address, [hi, lo])

    def output_speed(self, rad_s: float) -> None:
        """Output machine speed set point."""
        self._f32(1, rad_s)

    def input_torque(self, nm: float) -> None:
        """Input machine torque set point."""
        self._f32(3, nm)

    def oil_set_point(self, c: float) -> None:
        """Oil conditioning set point (degC; int16, 0.1 degC)."""
        self._call("write_register", 5, round(c * 10.0) & 0xFFFF)

    def oil_c(self) -> float:
        """Oil temperature (degC; int16, 0.1 degC)."""
        raw = int(self._call("read_input_registers", 8, count=1).registers[0])
        return (raw - 0x10000 if raw & 0x8000 else raw) / 10.0

    def line_pressure_bar(self) -> float:
        """Line pressure at the transmission's test port (bar)."""
        regs = self._call("read_input_registers", 30, count=2).registers
        value: float = struct.unpack(">f", struct.pack(">HH", regs[0], regs[1]))[0]
        return value

    def park(self) -> tuple[float, int]:
        """Return the torque the park pawl holds (N*m) and its ratchet count (input 26-28)."""
        regs = self._call("read_input_registers", 26, count=3).registers
        torque: float = struct.unpack(">f", struct.pack(">HH", regs[0], regs[1]))[0]
        return torque, int(regs[2])

    def actuals(self) -> PlcActuals:
        """Read speeds, torques, status, fault, mode and the clutch pressures."""
        regs = self._call("read_input_registers", 0, count=24).registers
        f = [
            struct.unpack(">f", struct.pack(">HH", regs[i], regs[i + 1]))[0] for i in range(0, 8, 2)
        ]
        p = [
            struct.unpack(">f", struct.pack(">HH", regs[i], regs[i + 1]))[0]
            for i in range(12, 24, 2)
        ]
        return PlcActuals(f[0], f[1], f[2], f[3], regs[9], regs[10], regs[11],
                          dict(zip(self.elements, p, strict=True)))  # fmt: skip

    def close(self) -> None:
        """Stop beating, disconnect."""
        self._stop.set()
        self._thread.join(1.0)
        self.client.close()  # type: ignore[no-untyped-call]


class Tcu:
    """The TCU over CAN: command frames out, status frames in, UDS on request."""

    #: the status signal that says the TCU's command timed out (its safe state: zero pressure)
    TIMEOUT_SIGNAL = "TCU_Pressures_B.CmdTimeout"

    def __init__(self, plan: Plan, comms: Comms | None = None) -> None:
        """Open the bus, load the DBC, start the cyclic command frames."""
        c = plan.can
        self.plan = plan
        self.comms = comms or Comms()
        db = cantools.database.load_file(str(Path(plan.dbc_file)))
        if not isinstance(db, cantools.database.can.Database):
            raise BenchError(f"{plan.dbc_file} is not a CAN database")
        self.db = db
        kw: dict[str, Any] = {"interface": c.interface, "channel": c.channel}
        if c.interface == "socketcand":
            kw |= {"host": c.host, "port": c.port}
        try:
            self.bus = can.Bus(**kw)
        except Exception as err:
            raise BenchError(f"cannot open CAN {c.interface}:{c.channel}: {err}") from err
        self.values: dict[str, float] = {}
        self.stamp: dict[str, float] = {}
        #: status frames that reported a command timeout (a window compares two readings)
        self.timeouts_reported = 0
        self._rx = {self.db.get_message_by_name(m).frame_id: m for m in c.status_messages}
        self.notifier = can.Notifier(self.bus, [self._on_frame])
        self.pressures = dict.fromkeys(plan.elements, 0.0)
        self.pump = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._counter = 0
        self.sent = 0
        #: the command's generation (+1 per :meth:`command`), and when each generation's first
        #: frames went out (monotonic, after ``bus.send`` returned): a timed procedure's clock
        self._generation = 0
        self._sent_at: dict[int, float] = {}
        self._sent_cond = threading.Condition(self._lock)
        self._thread = threading.Thread(target=self._send_loop, name="eol-cmd", daemon=True)
        self._thread.start()

    def _on_frame(self, msg: can.Message) -> None:
        name = self._rx.get(msg.arbitration_id)
        if name is None or msg.is_extended_id:
            return
        try:
            sig = self.db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
        except Exception:  # a corrupt frame is dropped, as a real ECU would
            return
        if not isinstance(sig, dict):
            return
        now = time.monotonic()
        for k, v in sig.items():
            self.values[f"{name}.{k}"] = float(v)  # type: ignore[arg-type]
            self.stamp[f"{name}.{k}"] = now
        if f"{name}.CmdTimeout" == self.TIMEOUT_SIGNAL and sig.get("CmdTimeout"):
            self.timeouts_reported += 1

    def command(self, pressures: dict[str, float]) -> int:
        """Set the pressure commands (bar) the cyclic frames carry from now on.

        Return the command's generation, for :meth:`sent_at`.
        """
        with self._lock:
            self.pressures = {e: float(pressures.get(e, 0.0)) for e in self.plan.elements}
            self._generation += 1
            return self._generation

    def sent_at(self, generation: int, timeout_s: float = 1.0) -> float:
        """Wait until a command generation's first frames are sent; return when (monotonic).

        :raises BenchError: not sent within ``timeout_s`` (the bus refuses frames).
        """
        with self._sent_cond:
            if not self._sent_cond.wait_for(lambda: generation in self._sent_at, timeout_s):
                raise BenchError(f"command {generation} not sent within {timeout_s} s")
            return self._sent_at[generation]

    def gear(self, gear: str, bar: float) -> None:
        """Command a gear's elements at ``bar``, all others released."""
        els = self.plan.gears[gear]
        self.command({e: bar for e in els})

    def _frames(self) -> tuple[int, list[can.Message]]:
        c = self.plan.can
        with self._lock:
            generation = self._generation
            signals: dict[str, dict[str, float]] = {}
            for el, target in c.commands.items():
                msg, sig = target.split(".")
                signals.setdefault(msg, {})[sig] = self.pressures[el]
            pump_msg, pump_sig = c.pump_signal.split(".")
            signals.setdefault(pump_msg, {})[pump_sig] = 1.0 if self.pump else 0.0
        out = []
        for name, values in signals.items():
            m = self.db.get_message_by_name(name)
            data = {s.name: 0.0 for s in m.signals} | values
            data["Alive"] = self._counter % 16
            data["Checksum"] = 0
            raw = bytes(m.encode(data, strict=False))
            data["Checksum"] = crc8(raw, m.frame_id)
            out.append(
                can.Message(
                    arbitration_id=m.frame_id,
                    data=bytes(m.encode(data, strict=False)),
                    is_extended_id=False,
                )
            )
        self._counter += 1
        return generation, out

    def _send_loop(self) -> None:
        period = self.plan.can.command_period_s
        nxt = time.monotonic()
        while not self._stop.is_set():
            generation, frames = self._frames()
            ok = 0
            for msg in frames:
                try:
                    self.bus.send(msg, timeout=0.1)
                    self.sent += 1
                    ok += 1
                except can.CanError:
                    pass  # the TCU's timeout will say so
            if ok == len(frames):
                self._stamp(generation, time.monotonic())
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -period:  # fell far behind: resynchronise, do not burst
                nxt = time.monotonic()
            elif delay > 0:
                time.sleep(delay)

    def _stamp(self, generation: int, t: float) -> None:
        with self._sent_cond:
            if generation not in self._sent_at:
                self._sent_at[generation] = t
                for old in [g for g in self._sent_at if g < generation - 64]:
                    del self._sent_at[old]
                self._sent_cond.notify_all()

    def signal(self, name: str, max_age_s: float = 0.5) -> float:
        """Return the latest value of ``Message.Signal`` (fresh within ``max_age_s``)."""
        t = self.stamp.get(name)
        if t is None or time.monotonic() - t > max_age_s:
            raise BenchError(f"no fresh {name} from the TCU")
        return self.values[name]

    def uds(self) -> Uds:
        """Return a udsoncan client (a context manager, retrying) over ISO-TP or DoIP."""
        u = self.plan.uds
        conn: Any
        if u.transport == "doip":
            try:
                conn = doip.connection(u)
            except (OSError, ImportError) as err:
                raise BenchError(f"cannot reach the TCU over DoIP: {err}") from err
        else:
            address = isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=u.request_id, rxid=u.response_id
            )
            stack = isotp.NotifierBasedCanStack(
                self.bus, self.notifier, address=address,
                params={"blocking_send": True, "stmin": 0, "blocksize": 8},
            )  # fmt: skip
            conn = PythonIsoTpConnection(stack)
        cfg = dict(udsoncan.configs.default_client_config)
        # udsoncan waits min(request_timeout, p2) for the first answer, p2_star after a 0x78,
        # and never longer than request_timeout in all; without server timing the plan's own
        cfg["p2_timeout"] = u.p2_timeout_s
        cfg["p2_star_timeout"] = u.p2_star_timeout_s
        cfg["request_timeout"] = u.request_timeout_s
        cfg["use_server_timing"] = False
        mask = u.key_mask

        def key(level: int, seed: bytes, params: object) -> bytes:  # udsoncan's keywords
            return (int.from_bytes(seed, "big") ^ mask).to_bytes(4, "big")

        cfg["security_algo"] = key
        cfg["input_output"] = {0x0201 + k: ">H" for k in range(len(self.plan.elements))}
        client = Client(conn, config=cfg)  # type: ignore[arg-type]
        return Uds(client, u.retries, self.comms)

    def close(self) -> None:
        """Stop the command frames, the notifier and the bus."""
        self._stop.set()
        self._thread.join(1.0)
        self.notifier.stop()
        self.bus.shutdown()


class Uds:
    """A udsoncan client that sends an idempotent request again when its response is lost.

    Retried after a ``TimeoutException`` (up to ``retries`` times, each counted): session
    control (entering the session it is in is harmless; on this TCU it relocks, so the
    procedures change session before they unlock), tester present, read data by identifier,
    routine results (31 03). Never retried: routine start (31 01: a second start restarts a
    shift or a park request), security access (a resent key may count as a wrong one), IO
    control, write data, ECU reset, clear DTCs -- their timeout ends the procedure.
    udsoncan empties the receive queue before each request, so a late answer to the lost
    attempt that comes before the retry is dropped; one that comes after it is the same answer.
    """

    def __init__(self, client: Client, retries: int, comms: Comms) -> None:
        """Wrap ``client``."""
        self.client, self.retries, self.comms = client, retries, comms

    def __enter__(self) -> Uds:
        """Open the ISO-TP connection."""
        self.client.__enter__()  # type: ignore[no-untyped-call]
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Close it."""
        self.client.__exit__(kind, err, tb)  # type: ignore[no-untyped-call]

    def _retried(self, call: Callable[[], T]) -> T:
        for attempt in range(self.retries + 1):
            if attempt:
                self.comms.count("uds_retries")
            try:
                return call()
            except TimeoutException:
                self.comms.count("uds_timeouts")
                if attempt == self.retries:
                    raise
        raise AssertionError("unreachable")

    def _once(self, call: Callable[[], T]) -> T:
        try:
            return call()
        except TimeoutException:
            self.comms.count("uds_timeouts")
            raise

    def change_session(self, session: int) -> Any:
        """10 xx (retried)."""
        return self._retried(lambda: self.client.change_session(session))

    def tester_present(self) -> Any:
        """3E 00 (retried)."""
        return self._retried(self.client.tester_present)

    def read_data_by_identifier(self, did: int) -> Any:
        """22 xxxx (retried)."""
        return self._retried(lambda: self.client.read_data_by_identifier(did))

    def get_routine_result(self, rid: int, data: bytes | None = None) -> Any:
        """31 03 xxxx (retried)."""
        return self._retried(lambda: self.client.get_routine_result(rid, data=data))

    def unlock_security_access(self, level: int) -> Any:
        """27 01 / 27 02 (not retried)."""
        return self._once(lambda: self.client.unlock_security_access(level))

    def start_routine(self, rid: int, data: bytes | None = None) -> Any:
        """31 01 xxxx (not retried)."""
        return self._once(lambda: self.client.start_routine(rid, data=data))


class Bench:
    """Both sides of the bench, opened from a plan."""

    def __init__(self, plan: Plan) -> None:
        """Connect to the PLC and the TCU."""
        self.plan = plan
        self.comms = Comms()
        if plan.plc == "s7":
            from automation.plc_s7 import S7Plc

            self.plc: Plc | S7Plc = S7Plc(plan, self.comms)
        else:
            self.plc = Plc(plan, self.comms)
        try:
            self.tcu = Tcu(plan, self.comms)
        except Exception:
            self.plc.close()
            raise

    def wait(self, seconds: float) -> None:
        """Let the bench run (real time)."""
        time.sleep(seconds)

    def sample(self, seconds: float, every_s: float = 0.02) -> Iterator[PlcActuals]:
        """PLC actual values every ``every_s`` for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            yield self.plc.actuals()
            time.sleep(every_s)

    def close(self) -> None:
        """Disconnect everything."""
        self.tcu.close()
        self.plc.close()
