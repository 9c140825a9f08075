"""Modbus/TCP server (pymodbus, pinned) over a :class:`~bench_server.core.image.ProcessImage`.

pymodbus does the framing and function-code dispatch; this module supplies the datastore and,
before pymodbus decodes a request, the spec's checks (:mod:`bench_server.io.modbus_checks`:
unsupported function -> exception 01, quantity or byte count out of limits or inconsistent ->
03, both with the request's function code | 0x80).  Reads come from the image the cycle
publishes; writes are validated against the tag map (02: not a writable tag or a split 32-bit
tag; 03: out of range, not applied) and queued as ``(name, value)`` for the cycle to apply at
its boundary, so the cycle stays the single writer.  Addresses are 0-based on the wire;
``one_based`` shifts the configured map by one for automation written against 1-based
references.  Requests for another unit id get exception 0x0B (gateway target failed to
respond), whatever the function code: the ones pymodbus answers without the datastore (07,
08, 0B, 0C, 11, 2B) and the ones the checks refuse are refused on receipt.
FC05/FC06 answer with the echo of the request (the spec's normal response) although the
value reaches the image only at the next cycle boundary.
"""

from __future__ import annotations

import collections
import logging
from typing import TYPE_CHECKING, Any

from pymodbus import ModbusDeviceIdentification
from pymodbus.constants import ExcCodes
from pymodbus.datastore import ModbusServerContext
from pymodbus.pdu import DecodePDU, ExceptionResponse, ModbusPDU
from pymodbus.pdu.register_message import ReadWriteMultipleRegistersRequest
from pymodbus.server import ModbusTcpServer

from bench_server import __version__
from bench_server.core.errors import ListenError
from bench_server.core.image import ProcessImage, Table
from bench_server.io.endpoint import FieldbusKind, bind_cause, cannot_listen
from bench_server.io.impair_tcp import ImpairedListener, layer_of, put_in_front
from bench_server.io.modbus_checks import ILLEGAL_VALUE, check

if TYPE_CHECKING:
    from collections.abc import Sequence

    from bench_server.io.endpoint import EndpointContext

TABLE_OF_FC = {1: Table.COIL, 5: Table.COIL, 15: Table.COIL, 2: Table.DISCRETE_INPUT,
               3: Table.HOLDING, 6: Table.HOLDING, 16: Table.HOLDING, 22: Table.HOLDING,
               23: Table.HOLDING, 4: Table.INPUT}  # fmt: skip
EXC = {0x02: ExcCodes.ILLEGAL_ADDRESS, 0x03: ExcCodes.ILLEGAL_VALUE}
ECHOED_FC = (5, 6)  # single writes: pymodbus builds the answer from a read-back
IDENTITY = {  # FC2B 0E: the spec's basic objects, mandatory (pymodbus' default has none)
    "VendorName": "bench-server",
    "ProductCode": "BENCH-PLC",
    "MajorMinorRevision": __version__,
}


class _Refused(ModbusPDU):
    """A request for another unit id that pymodbus would answer without the datastore."""

    def __init__(self, request: ModbusPDU) -> None:
        super().__init__(dev_id=request.dev_id, transaction_id=request.transaction_id)
        self.function_code = request.function_code

    async def datastore_update(self, context: Any, device_id: int) -> ModbusPDU:
        return ExceptionResponse(self.function_code, ExcCodes.GATEWAY_NO_RESPONSE)


class _Rejected(ModbusPDU):
    """A request the spec's checks refuse: answered ``function_code | 0x80, code``."""

    def __init__(self, function_code: int, code: int) -> None:
        super().__init__()
        self.function_code, self.code = function_code, code

    async def datastore_update(self, context: Any, device_id: int) -> ModbusPDU:
        return ExceptionResponse(self.function_code, self.code)


class _CheckedDecoder(DecodePDU):
    """pymodbus' request decoder behind the spec's checks (it sees only what they pass)."""

    def decode(self, frame: bytes) -> ModbusPDU | None:
        if (code := check(frame)) is not None:
            return _Rejected(frame[0], code)
        pdu = super().decode(frame)  # None: a structure the checks let through (08, 2B)
        return pdu if pdu is not None else _Rejected(frame[0], ILLEGAL_VALUE)


class _ReadWrite(ReadWriteMultipleRegistersRequest):
    """FC17 with its read range checked before the write is queued (02: nothing is done)."""

    async def datastore_update(self, context: Any, device_id: int) -> ModbusPDU:
        ep = context.ep
        if device_id in (ep.unit_id, 0):
            at = self.read_address - ep.offset
            if isinstance(ep.image.read(Table.HOLDING, at, self.read_count), int):
                return ExceptionResponse(self.function_code, ExcCodes.ILLEGAL_ADDRESS)
        return await super().datastore_update(context, device_id)


class _Context(ModbusServerContext):
    """Duck-typed pymodbus 3.16 context (``old_simulator`` path) over the image."""

    simdevices: list[Any] = []  # noqa: RUF012 - pymodbus reads it as a class attribute
    old_simulator = True

    def __init__(self, endpoint: ModbusEndpoint) -> None:  # no super(): it builds SimDevices
        self.ep = endpoint
        self._echo: list[int] | None = None  # the accepted FC05/06 value, for its answer

    def device_ids(self) -> list[int]:
        return [self.ep.unit_id]

    async def async_getValues(  # noqa: N802 - pymodbus' name
        self, device_id: int, func_code: int, address: int, count: int = 1
    ) -> list[int] | list[bool] | ExcCodes:
        ep = self.ep
        if device_id not in (ep.unit_id, 0):
            return ExcCodes.GATEWAY_NO_RESPONSE
        table = TABLE_OF_FC.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        if func_code in ECHOED_FC and self._echo is not None:
            echo, self._echo = self._echo, None
            return [bool(v) for v in echo] if table == Table.COIL else echo
        res = ep.image.read(table, address - ep.offset, count)
        ep.reads += 1
        if isinstance(res, int):
            return EXC[res]
        return [bool(v) for v in res] if table in (Table.COIL, Table.DISCRETE_INPUT) else res

    async def async_setValues(  # noqa: N802 - pymodbus' name
        self, device_id: int, func_code: int, address: int, values: Sequence[int] | Sequence[bool]
    ) -> ExcCodes | None:
        ep = self.ep
        if device_id not in (ep.unit_id, 0):
            return ExcCodes.GATEWAY_NO_RESPONSE
        table = TABLE_OF_FC.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        res = ep.image.check_write(table, address - ep.offset, [int(v) for v in values])
        if isinstance(res, int):
            return EXC[res]
        if len(ep.inbox) + len(res) > ep.inbox.maxlen:  # type: ignore[operator]
            return ExcCodes.DEVICE_BUSY
        ep.inbox.extend(res)
        ep.writes += 1
        if func_code in ECHOED_FC:
            self._echo = [int(v) for v in values]
        return None


class ModbusEndpoint:
    """The bench PLC's Modbus/TCP server.

    :param image: the process image it serves.
    :param host: bind address (loopback by default).
    :param port: TCP port.
    :param unit_id: the unit (device) id it answers.
    :param one_based: shift addresses by one (1-based references on the wire).

    Construct it inside the running event loop (pymodbus binds its server to it).
    """

    def __init__(
        self, image: ProcessImage, host: str = "127.0.0.1", port: int = 5020,
        unit_id: int = 1, one_based: bool = False,
    ) -> None:  # fmt: skip
        """Prepare; the socket opens in :meth:`start`."""
        logging.getLogger("pymodbus").setLevel(logging.ERROR)  # its v4 deprecation notices
        self.image = image
        self.unit_id = unit_id
        self.offset = 1 if one_based else 0
        self.inbox: collections.deque[tuple[str, float]] = collections.deque(maxlen=10_000)
        self.reads = self.writes = self.exceptions = 0
        self.server = ModbusTcpServer(
            _Context(self), address=(host, port), trace_pdu=self._refuse_other_units,
            identity=ModbusDeviceIdentification(info_name=IDENTITY),  # type: ignore[no-untyped-call]
        )  # fmt: skip
        self.server.decoder = _CheckedDecoder(True)  # each connection's framer takes this one
        self.server.decoder.register(_ReadWrite)
        self._task: Any = None

    def _refuse_other_units(self, sending: bool, pdu: ModbusPDU) -> ModbusPDU:
        """Received requests for another unit id outside the datastore: answer 0x0B.

        Also those the checks refused: no unit behind a gateway answered them.  Every
        exception response sent, whoever built it, is counted here.
        """
        if sending:
            self.exceptions += isinstance(pdu, ExceptionResponse)
            return pdu
        served = pdu.function_code in TABLE_OF_FC and not isinstance(pdu, _Rejected)
        if pdu.dev_id in (self.unit_id, 0) or served:
            return pdu  # datastore function codes: refused by the context
        return _Refused(pdu)

    async def start(self) -> None:
        """Listen (raises ``OSError`` if the address cannot be bound)."""
        try:
            await self.server.serve_forever(background=True)
        except RuntimeError as err:
            raise ListenError(f"cannot listen for Modbus/TCP: {err}") from err
        self._task = True

    @property
    def port(self) -> int:
        """The TCP port listened on (the configured one, or the one picked for port 0)."""
        sockets = getattr(self.server.transport, "sockets", None) or ()
        return int(sockets[0].getsockname()[1]) if sockets else 0

    def drain(self) -> list[tuple[str, float]]:
        """Cycle side: the accepted writes since the last cycle, in order."""
        out = list(self.inbox)
        self.inbox.clear()
        return out

    async def close(self) -> None:
        """Stop serving (idempotent)."""
        if self._task is not None:
            self._task = None
            await self.server.shutdown()  # type: ignore[no-untyped-call]

    def status(self) -> dict[str, int]:
        """Request counters."""
        return {"reads": self.reads, "writes": self.writes, "exceptions": self.exceptions}


class ModbusKind(FieldbusKind):
    """The ``modbus`` endpoint kind: the process image over Modbus/TCP."""

    name = "modbus"
    status_path = ("plc", "fieldbus", "ModbusEndpoint")

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration; the server listens from :meth:`open`."""
        self._cfg = ctx.cfg.modbus
        image = ctx.station.image
        assert image is not None
        self._image = image
        self._faults = layer_of(ctx)
        self.proxy: ImpairedListener | None = None

    async def open(self) -> None:
        """Listen (behind the fault layer's proxy when it is on)."""
        mc = self._cfg
        host, port = ("127.0.0.1", 0) if self._faults is not None else (mc.host, mc.port)
        self.server = ModbusEndpoint(self._image, host, port, mc.unit_id, mc.one_based)
        try:
            await self.server.start()
            if self._faults is not None:
                self.proxy = await put_in_front(
                    self._faults, "modbus", mc.host, mc.port, self.server.port
                )
        except OSError as err:  # pymodbus does not say why: ask the socket
            why = bind_cause(mc.host, mc.port) or err
            raise cannot_listen("modbus.port", "Modbus/TCP", f"{mc.host}:{mc.port}", why) from err

    async def close(self) -> None:
        """Stop serving."""
        if self.proxy is not None:
            await self.proxy.close()
        await super().close()

    def describe(self) -> str:
        """Address, unit, numbering, tags."""
        mc = self._cfg
        port = (
            self.proxy.port if self.proxy is not None
            else self.server.port if self.server is not None else mc.port
        )  # fmt: skip
        return (
            f"tcp://{mc.host}:{port} unit {mc.unit_id}, "
            f"{'1' if mc.one_based else '0'}-based, {len(self._image.tags)} tags"
        )


def make(ctx: EndpointContext) -> ModbusKind:
    """Registry factory of the ``modbus`` kind."""
    return ModbusKind(ctx)
