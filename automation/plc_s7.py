"""The bench PLC over S7 (python-snap7's client): the same PLC as :class:`automation.bench.Plc`.

The shipped tag map's S7 addresses: DB1 the commands (``DBX0.0``..``DBX0.5`` power, pump,
guard, drives, e-stop, reset; ``DBW2`` heartbeat; ``DBD4`` output speed and ``DBD8`` input
torque set points, REAL; ``DBW12`` oil set point, INT in 0.1 degC), DB2 the actual values
(REALs from byte 0: speeds, torques; ``DBW16`` oil temperature; the six pressures from byte
18; the park torque at 46 and the line pressure at 50), DB3 status word, fault code and mode
(``DBW0``/``DBW2``/``DBW4``) and the park ratchet count (``DBW8``).  A command bit is written
as S7 clients do: the byte is read, the bit set, the byte written.

A request whose connection broke is sent again on a new connection, up to ``[s7] attempts``
tries, as the Modbus client does (counted as ``s7_reconnects`` and ``s7_retries``); a refused
item (the server answered, and said no) is not retried.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import TYPE_CHECKING, Any, ClassVar

import snap7
from snap7.error import S7ConnectionError, S7ProtocolError, S7TimeoutError
from snap7.type import Area

from automation.bench import BenchError, Comms, PlcActuals

if TYPE_CHECKING:
    from automation.plan import Plan

COMMANDS, VALUES, STATUS = 1, 2, 3
LOST = (S7ConnectionError, S7TimeoutError, OSError)


class S7Plc:
    """The bench PLC over S7 (ISO-on-TCP), with the heartbeat."""

    BITS: ClassVar[dict[str, int]] = {
        "power_on": 0, "pump_on": 1, "guard_closed": 2, "drives_enable": 3, "estop": 4,
        "reset": 5,
    }  # fmt: skip

    def __init__(self, plan: Plan, comms: Comms | None = None) -> None:
        """Connect; start beating."""
        s = plan.s7
        self.where = (s.host, s.rack, s.slot, s.port)
        self.elements = plan.elements
        self.attempts, self.backoff_s = s.attempts, s.backoff_s
        self.comms = comms or Comms()
        self.client = snap7.Client()
        try:
            self.client.connect(*self.where)
        except LOST as err:
            raise BenchError(f"no S7 server at {s.host}:{s.port}: {err}") from err
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = 0
        self._thread = threading.Thread(target=self._heartbeat, name="heartbeat", daemon=True)
        self._thread.start()

    def _call(self, fn: str, *args: Any) -> Any:
        """One request; on a lost connection: reconnect and send it again."""
        with self._lock:
            last: Exception | None = None
            for attempt in range(self.attempts):
                if attempt:
                    time.sleep(self.backoff_s * 2 ** (attempt - 1))
                if not self.client.get_connected():
                    try:
                        self.client.connect(*self.where)
                    except LOST as err:
                        last = err
                        continue
                    self.comms.count("s7_reconnects")
                if attempt:
                    self.comms.count("s7_retries")
                try:
                    return getattr(self.client, fn)(*args)
                except S7ProtocolError as err:
                    raise BenchError(f"S7 {fn}{args}: {err}") from err
                except LOST as err:
                    self.client.disconnect()
                    last = err
            raise BenchError(f"S7 {fn}{args}: no answer in {self.attempts} tries: {last}")

    def _heartbeat(self) -> None:
        while not self._stop.wait(0.1):
            self._beat = (self._beat + 1) & 0xFFFF
            try:
                self._call("db_write", COMMANDS, 2, bytearray(struct.pack(">H", self._beat)))
            except Exception:  # tries again at the next beat
                continue

    def set(self, coil: str, on: bool) -> None:
        """Write one command bit (the byte read, the bit set, the byte written)."""
        self._call("db_write_bool", COMMANDS, 0, self.BITS[coil], on)

    def _real(self, offset: int, value: float) -> None:
        self._call("db_write", COMMANDS, offset, bytearray(struct.pack(">f", value)))

    def output_speed(self, rad_s: float) -> None:
        """Output machine speed set point (DB1.DBD4)."""
        self._real(4, rad_s)

    def input_torque(self, nm: float) -> None:
        """Input machine torque set point (DB1.DBD8)."""
        self._real(8, nm)

    def oil_set_point(self, c: float) -> None:
        """Oil conditioning set point (DB1.DBW12, INT in 0.1 degC)."""
        self._call("db_write", COMMANDS, 12, bytearray(struct.pack(">h", round(c * 10.0))))

    def oil_c(self) -> float:
        """Oil temperature (DB2.DBW16, INT in 0.1 degC)."""
        raw: int = struct.unpack(">h", self._call("db_read", VALUES, 16, 2))[0]
        return raw / 10.0

    def line_pressure_bar(self) -> float:
        """Line pressure at the transmission's test port (DB2.DBD50, bar)."""
        value: float = struct.unpack(">f", self._call("db_read", VALUES, 50, 4))[0]
        return value

    def park(self) -> tuple[float, int]:
        """Return the park pawl's torque (DB2.DBD46, N*m) and ratchet count (DB3.DBW8)."""
        torque: float = struct.unpack(">f", self._call("db_read", VALUES, 46, 4))[0]
        count: int = struct.unpack(">H", self._call("db_read", STATUS, 8, 2))[0]
        return torque, count

    def actuals(self) -> PlcActuals:
        """Speeds, torques, status, fault, mode and the clutch pressures (one read job)."""
        items = [{"area": Area.DB, "db_number": VALUES, "start": 0, "size": 42},
                 {"area": Area.DB, "db_number": STATUS, "start": 0, "size": 6}]  # fmt: skip
        values, status = self._call("read_multi_vars", items)[1]  # one job: one cycle
        status_word, fault, mode = struct.unpack(">HHH", status)
        w_in, w_out, t_in, t_out = struct.unpack_from(">ffff", values, 0)
        p = struct.unpack_from(">6f", values, 18)
        return PlcActuals(w_in, w_out, t_in, t_out, status_word, fault, mode,
                          dict(zip(self.elements, p, strict=True)))  # fmt: skip

    def close(self) -> None:
        """Stop beating, disconnect."""
        self._stop.set()
        self._thread.join(1.0)
        self.client.disconnect()
