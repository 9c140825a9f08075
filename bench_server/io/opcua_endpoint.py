"""OPC UA server (asyncua, pinned) over the same :class:`~bench_server.core.image.ProcessImage`.

One variable per tag under ``Objects/PLC``, node id ``ns=<namespace>;s=<tag name>``.  Types:
``bool`` -> Boolean, ``float32`` -> Float, integers -> Int16/UInt16/Int32, a scaled integer
tag -> Double (its engineering value).  Values are copied from the image every
``push_interval_s`` when they changed (subscriptions see them).  Writes by clients are
checked here before asyncua stores them: a tag not marked writable -> ``BadUserAccessDenied``
(asyncua also refuses it by the node's access level), a value out of the tag's range or
type -> ``BadOutOfRange``, a wrong variant type -> ``BadTypeMismatch``; accepted writes are
queued as ``(name, value)`` for the cycle, the single writer.  Remote admin logins are off:
every client is a plain user.  No security policy (loopback by default).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import asyncua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.address_space import AttributeService
from asyncua.server.server import Server

from bench_server.core.errors import BenchValueError, ConfigError, ListenError
from bench_server.core.image import DType, ProcessImage, Tag
from bench_server.core.signals import unit_of
from bench_server.io.endpoint import FieldbusKind, cancel, cannot_listen
from bench_server.io.impair_tcp import ImpairedListener, layer_of, put_in_front

if TYPE_CHECKING:
    from asyncua.common.node import Node

    from bench_server.io.endpoint import EndpointContext

#: asyncua's ``ua`` types are NewType wrappers mypy cannot follow through plain ints and strs
ua: Any = asyncua.ua
_ADMIN = User(role=UserRole.Admin)

VARIANT = {
    DType.BOOL: ua.VariantType.Boolean,
    DType.FLOAT32: ua.VariantType.Float,
    DType.INT16: ua.VariantType.Int16,
    DType.UINT16: ua.VariantType.UInt16,
    DType.INT32: ua.VariantType.Int32,
}


def variant_type(tag: Tag) -> ua.VariantType:
    """OPC UA type of a tag's node."""
    if tag.scale != 1.0 and tag.dtype not in (DType.BOOL, DType.FLOAT32):
        return ua.VariantType.Double
    return VARIANT[tag.dtype]


def _as_value(tag: Tag, value: float) -> Any:
    vt = variant_type(tag)
    if vt == ua.VariantType.Boolean:
        return bool(value)
    if vt in (ua.VariantType.Float, ua.VariantType.Double):
        return float(value)
    return round(value)


#: UNECE Recommendation 20 common codes of the units the tag names end with
UNECE = {
    "rad/s": ("2A", "rad/s", "radian per second"),
    "N*m": ("NU", "N·m", "newton metre"),
    "bar": ("BAR", "bar", "bar"),
    "W": ("WTT", "W", "watt"),
    "degC": ("CEL", "°C", "degree Celsius"),
    "s": ("SEC", "s", "second"),
    "rpm": ("RPM", "r/min", "revolutions per minute"),
    "mA": ("4K", "mA", "milliampere"),
}


def unit_id(code: str) -> int:
    """Return the OPC UA ``UnitId`` of a UNECE code (Part 8: its bytes, first one highest)."""
    out = 0
    for c in code.encode("ascii"):
        out = out << 8 | c
    return out


async def _add_analog_properties(node: Node, tag: Tag, ns: int) -> None:
    """Give an analog variable ``EngineeringUnits`` (UNECE) and, with a range, ``EURange``."""
    if tag.dtype == DType.BOOL:
        return
    unit = UNECE.get(unit_of(tag.name))
    if unit is not None:
        code, symbol, name = unit
        eu = ua.EUInformation(
            NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
            UnitId=unit_id(code),
            DisplayName=ua.LocalizedText(symbol),
            Description=ua.LocalizedText(name),
        )
        await node.add_property(
            ua.NodeId(f"{tag.name}.EngineeringUnits", ns),
            ua.QualifiedName("EngineeringUnits", 0),
            eu,
            datatype=ua.NodeId(ua.ObjectIds.EUInformation),
        )
    if tag.minimum is not None and tag.maximum is not None:
        await node.add_property(
            ua.NodeId(f"{tag.name}.EURange", ns),
            ua.QualifiedName("EURange", 0),
            ua.Range(Low=float(tag.minimum), High=float(tag.maximum)),
            datatype=ua.NodeId(ua.ObjectIds.Range),
        )


class _CheckedAttributes(AttributeService):
    """asyncua's attribute service with the tag map's write rules in front of it."""

    def __init__(self, inner: AttributeService, endpoint: OpcUaEndpoint) -> None:
        super().__init__(inner._aspace)  # the same address space
        self.ep = endpoint

    async def write(self, params: Any, user: User = _ADMIN) -> list[Any]:
        ep = self.ep
        out: list[ua.StatusCode] = []
        for wv in params.NodesToWrite:
            tag = ep.tag_of.get(wv.NodeId)
            if tag is None or wv.AttributeId != ua.AttributeIds.Value:
                out += await super().write(ua.WriteParameters(NodesToWrite=[wv]), user)
                continue
            code = ep.check(tag, wv.Value)
            if code is None:
                code = (await super().write(ua.WriteParameters(NodesToWrite=[wv]), user))[0]
                if code.is_good():
                    v = wv.Value.Value.Value if wv.Value and wv.Value.Value else 0.0
                    ep.inbox.append((tag.name, float(v)))
                    ep.writes += 1
            if not code.is_good():
                ep.refused += 1
            out.append(code)
        return out


class OpcUaEndpoint:
    """The bench PLC's OPC UA server.

    :param image: the process image it serves.
    :param endpoint: ``opc.tcp://host:port`` (port 0: any free port).
    :param namespace_uri: namespace of the tag nodes.
    :param push_interval_s: how often changed values are copied into the nodes.
    """

    def __init__(
        self,
        image: ProcessImage,
        endpoint: str = "opc.tcp://127.0.0.1:4840",
        namespace_uri: str = "urn:bench-server:plc",
        push_interval_s: float = 0.01,
    ) -> None:
        """Prepare; the server starts in :meth:`start`."""
        url = urlparse(endpoint)
        if url.scheme != "opc.tcp" or not url.hostname:
            raise BenchValueError(f"not an opc.tcp://host:port URL: {endpoint!r}")
        for name in ("asyncua", "asyncua.server", "asyncua.uaprotocol"):
            logging.getLogger(name).setLevel(logging.ERROR)  # no-security and session notices
        # its start failure (a taken port): reported once, by us, as a configuration error
        logging.getLogger("asyncua.server.server").setLevel(logging.CRITICAL)
        self.image = image
        self.url = endpoint
        self.namespace_uri = namespace_uri
        self.push_interval_s = push_interval_s
        self.inbox: collections.deque[tuple[str, float]] = collections.deque(maxlen=10_000)
        self.tag_of: dict[ua.NodeId, Tag] = {}
        self.writes = self.refused = self.pushes = 0
        self.server: Server | None = None
        self.ns = 0
        self._nodes: list[tuple[Tag, Node, ua.VariantType]] = []
        self._last: dict[str, float] = {}
        self._task: asyncio.Task[None] | None = None
        #: where to bind instead of the URL's address (behind the fault layer's proxy)
        self.bind: tuple[str, int] | None = None

    def check(self, tag: Tag, dv: ua.DataValue | None) -> ua.StatusCode | None:
        """Why a client's write of ``dv`` to ``tag`` is refused, or None if it is accepted."""
        if not tag.writable:
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        var = dv.Value if dv is not None else None
        if var is None or var.VariantType != variant_type(tag):
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        try:
            value = float(var.Value)
        except (TypeError, ValueError):
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        if not tag.in_range(value):
            return ua.StatusCode(ua.StatusCodes.BadOutOfRange)
        try:
            tag.encode(value)
        except (ValueError, OverflowError):
            return ua.StatusCode(ua.StatusCodes.BadOutOfRange)
        return None

    async def start(self) -> None:
        """Build the address space and listen (``OSError`` if the port cannot be bound)."""
        server = Server()
        await server.init()
        server.set_endpoint(self.url)
        if self.bind is not None:  # advertise the URL, listen behind the proxy
            server.socket_address = self.bind
        server.set_server_name("bench-server PLC")
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        server.allow_remote_admin(False)
        self.ns = await server.register_namespace(self.namespace_uri)
        # the folder is ours: browse path Objects/<ns>:PLC (namespace 0 is the OPC Foundation's)
        folder = await server.nodes.objects.add_folder(
            ua.NodeId("PLC", self.ns), ua.QualifiedName("PLC", self.ns)
        )
        for tag in self.image.tags.values():
            vt = variant_type(tag)
            nid = ua.NodeId(tag.name, self.ns)
            value = self.image.value(tag.name)
            node = await folder.add_variable(
                nid, ua.QualifiedName(tag.name, self.ns), ua.Variant(_as_value(tag, value), vt)
            )
            if tag.writable:
                await node.set_writable()
            await _add_analog_properties(node, tag, self.ns)
            self.tag_of[nid] = tag
            self._nodes.append((tag, node, vt))
            self._last[tag.name] = value
        iserver = server.iserver
        iserver.attribute_service = _CheckedAttributes(iserver.attribute_service, self)
        try:
            await server.start()
        except OSError:
            raise
        except Exception as err:  # asyncua wraps some bind failures
            raise ListenError(f"cannot listen for OPC UA on {self.url}: {err}") from err
        self.server = server
        self._task = asyncio.create_task(self._push(), name="opcua-push")

    @property
    def port(self) -> int:
        """The TCP port listened on."""
        bs = self.server.bserver if self.server is not None else None
        return int(bs.port) if bs is not None and bs.port is not None else 0

    async def _push(self) -> None:
        assert self.server is not None
        image, server = self.image, self.server
        while True:
            await asyncio.sleep(self.push_interval_s)
            for tag, node, vt in self._nodes:
                v = image.value(tag.name)
                last = self._last[tag.name]
                if v == last or (math.isnan(v) and math.isnan(last)):
                    continue
                self._last[tag.name] = v
                await server.write_attribute_value(
                    node.nodeid, ua.DataValue(ua.Variant(_as_value(tag, v), vt))
                )
                self.pushes += 1

    def drain(self) -> list[tuple[str, float]]:
        """Cycle side: the accepted writes since the last cycle, in order."""
        out = list(self.inbox)
        self.inbox.clear()
        return out

    async def close(self) -> None:
        """Stop serving (idempotent)."""
        task, self._task = self._task, None
        await cancel(task)
        if self.server is not None:
            server, self.server = self.server, None
            await server.stop()

    def status(self) -> dict[str, int]:
        """Write counters."""
        return {"writes": self.writes, "refused": self.refused, "pushes": self.pushes}


class OpcUaKind(FieldbusKind):
    """The ``opcua`` endpoint kind: the process image over OPC UA (node ids ``s=<tag>``)."""

    name = "opcua"
    status_path = ("plc", "fieldbus", "OpcUaEndpoint")

    def __init__(self, ctx: EndpointContext) -> None:
        """Check the endpoint URL; the server starts in :meth:`open`."""
        self._cfg = ctx.cfg.opcua
        image = ctx.station.image
        assert image is not None
        try:
            self.server = OpcUaEndpoint(image, self._cfg.endpoint, self._cfg.namespace_uri)
        except ValueError as err:
            raise ConfigError("configuration", "opcua.endpoint", str(err)) from err
        self._faults = layer_of(ctx)
        self.proxy: ImpairedListener | None = None

    async def open(self) -> None:
        """Start the server (behind the fault layer's proxy when it is on)."""
        try:
            if self._faults is not None:
                u = urlparse(self._cfg.endpoint)
                host = u.hostname or "127.0.0.1"
                self.proxy = await put_in_front(
                    self._faults, "opcua", host, 4840 if u.port is None else u.port, 0, serve=False
                )
                netloc = f"[{host}]" if ":" in host else host
                self.server.url = u._replace(netloc=f"{netloc}:{self.proxy.port}").geturl()
                self.server.bind = ("127.0.0.1", 0)
            await self.server.start()
            if self.proxy is not None:  # the server is up: clients may come in
                self.proxy.upstream = ("127.0.0.1", self.server.port)
                await self.proxy.serve()
        except OSError as err:
            url = self._cfg.endpoint
            raise cannot_listen("opcua.endpoint", "OPC UA", url, err.__cause__ or err) from err

    async def close(self) -> None:
        """Stop serving."""
        if self.proxy is not None:
            await self.proxy.close()
        await super().close()

    def describe(self) -> str:
        """URL, namespace."""
        oc, srv = self._cfg, self.server
        host = urlparse(oc.endpoint).hostname
        port = self.proxy.port if self.proxy is not None else srv.port
        return f"opc.tcp://{host}:{port} ns {oc.namespace_uri!r} (ns={srv.ns}), node ids s=<tag>"


def make(ctx: EndpointContext) -> OpcUaKind:
    """Registry factory of the ``opcua`` kind."""
    return OpcUaKind(ctx)
