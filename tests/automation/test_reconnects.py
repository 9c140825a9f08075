"""What a reconnect keeps: a client that drops its connection and comes back loses nothing.

Against ``bench-server run`` with real clients, no mocks (docs/protocols.md, "What a reconnect
keeps"):

* Modbus/TCP (pymodbus): the PLC's commands are the last values written, not a property of
  the connection. A client that writes them, disconnects and reconnects reads back exactly
  what it wrote, and the PLC keeps running as long as the heartbeat kept within the watchdog.
  A client that armed the watchdog and stays away longer gets the watchdog's fault reaction
  (fault 8, safe stop) -- from the watchdog alone: the commands are still what it wrote.
* UDS over socketcand (udsoncan): the session is the TCU's, not the TCP connection's. Closed
  and reopened within S3, tester present finds the extended session still active; after S3
  without a request the TCU is back in the default session.
"""

from __future__ import annotations

import struct
import time
from typing import TYPE_CHECKING

import can
import isotp
import pytest
import udsoncan
from pymodbus.client import ModbusTcpClient
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException

from automation.matrix import Server
from bench_server.config.loader import load_config
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator

CFG = load_config()
WATCHDOG_S, S3_S = CFG.plc.heartbeat_timeout_s, CFG.uds.s3_timeout_s
#: coils 0-5: power_on, pump_on, guard_closed, drives_enable, estop, reset
COILS = [True, True, True, True, False, False]
MODE_RUNNING, MODE_FAULT, FAULT_HEARTBEAT = 3, 4, 8
#: status word bits 2 fault, 4 guard closed, 5 pump (not ready, not running, no heartbeat)
STATUS_FAULT_GUARD_PUMP = 0b0011_0100
TCU_STATUS = 0x184  # its byte 1 is the UDS session (configs/tcu_eol.dbc)


def f32(value: float) -> list[int]:
    return list(struct.unpack(">HH", struct.pack(">f", value)))


#: holding 0-5: heartbeat, output speed set point (f32), input torque set point (f32),
#: oil set point (0.1 degC)
HOLDING = [1, *f32(120.0), *f32(40.0), 800]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("reconnects"))
    yield s
    s.stop()


def connect(server: Server) -> ModbusTcpClient:
    c = ModbusTcpClient("127.0.0.1", port=server.modbus_port, timeout=2.0)
    assert c.connect()  # type: ignore[no-untyped-call]
    return c


def commands(c: ModbusTcpClient) -> tuple[list[int], list[bool]]:
    holding = c.read_holding_registers(0, count=6, device_id=1).registers
    coils = c.read_coils(0, count=6, device_id=1).bits[:6]
    return list(holding), list(coils)


def plc_state(c: ModbusTcpClient) -> tuple[int, int, int]:
    """status word, fault code, mode (input 9-11)."""
    status, fault, mode = c.read_input_registers(9, count=3, device_id=1).registers
    return status, fault, mode


def test_modbus_commands_survive_a_reconnect_and_only_the_watchdog_faults(
    server: Server,
) -> None:
    c = connect(server)
    assert not c.write_coils(0, COILS, device_id=1).isError()
    assert not c.write_registers(1, HOLDING[1:], device_id=1).isError()
    assert not c.write_register(0, HOLDING[0], device_id=1).isError()  # arms the watchdog
    t_beat = time.monotonic()
    assert wait_for(lambda: commands(c) == (HOLDING, COILS), 5.0)  # the next cycle has them
    c.close()  # type: ignore[no-untyped-call]
    time.sleep(0.2 * WATCHDOG_S)
    c = connect(server)
    assert commands(c) == (HOLDING, COILS)  # nothing lost, nothing reset
    assert plc_state(c)[1:] == (0, MODE_RUNNING)
    assert time.monotonic() - t_beat < WATCHDOG_S  # (so the watchdog was never due)
    assert not c.write_register(0, 2, device_id=1).isError()  # a beat, then away for too long
    c.close()  # type: ignore[no-untyped-call]
    time.sleep(2.0 * WATCHDOG_S)
    c = connect(server)
    try:
        assert plc_state(c) == (STATUS_FAULT_GUARD_PUMP, FAULT_HEARTBEAT, MODE_FAULT)
        assert commands(c) == ([2, *HOLDING[1:]], COILS)  # the commands are still the client's

        # the safe stop: the output ramped down to standstill, the drives off
        def w_out() -> float:
            regs = c.read_input_registers(2, count=2, device_id=1).registers
            value: float = struct.unpack(">f", struct.pack(">HH", *regs))[0]
            return value

        assert wait_for(lambda: abs(w_out()) < CFG.plc.zero_speed_rad_s, 10.0)
    finally:
        c.close()  # type: ignore[no-untyped-call]


class Tester:
    """A udsoncan client over socketcand, and the session the TCU's status frame reports."""

    __test__ = False

    def __init__(self, server: Server) -> None:
        self.bus = can.Bus(interface="socketcand", host="127.0.0.1", port=server.can_port,
                           channel="vcan0")  # fmt: skip
        self.session: int | None = None
        self.notifier = can.Notifier(self.bus, [self._on_frame])
        stack = isotp.NotifierBasedCanStack(
            self.bus, self.notifier,
            address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9),
            params={"blocking_send": True},
        )  # fmt: skip
        cfg = dict(udsoncan.configs.default_client_config) | {"p2_timeout": 2.0}
        self.client = Client(PythonIsoTpConnection(stack), config=cfg)  # type: ignore[arg-type]
        self.client.open()  # type: ignore[no-untyped-call]

    def _on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == TCU_STATUS and not msg.is_extended_id:
            self.session = msg.data[1]

    def status_session(self) -> int | None:
        """The session in the next TCU_Status frame (100 ms) after now."""
        self.session = None
        assert wait_for(lambda: self.session is not None, 5.0)
        return self.session

    def close(self) -> None:
        self.client.close()  # type: ignore[no-untyped-call]
        self.notifier.stop()
        self.bus.shutdown()  # closes the socketcand TCP connection


def test_the_uds_session_is_the_tcus_not_the_connections(server: Server) -> None:
    t = Tester(server)
    try:
        assert t.status_session() == 1
        assert t.client.change_session(3).positive
        assert t.status_session() == 3
    finally:
        t.close()
    time.sleep(0.2 * S3_S)  # within S3: reopen, tester present
    t = Tester(server)
    try:
        assert t.status_session() == 3  # the session outlived the connection
        assert t.client.tester_present().positive
        seed = t.client.request_seed(1)  # 27 01: served only outside the default session
        assert seed.positive
        assert len(seed.service_data.seed) == 4
    finally:
        t.close()
    time.sleep(S3_S + 1.0)  # no request for longer than S3
    t = Tester(server)
    try:
        assert t.status_session() == 1  # S3 ended the extended session
        with pytest.raises(NegativeResponseException) as err:
            t.client.request_seed(1)
        assert err.value.response.code == 0x7F  # service not supported in active session
    finally:
        t.close()
