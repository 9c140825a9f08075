"""The station's audit trail: every command it takes and every event it raises, timestamped.

:class:`Trail` is the deque of ``(t_s, kind, fields)`` entries at :attr:`Station.audit
<bench_server.station.Station.audit>`, ``t_s`` the station's simulated time.  The station
appends to it through the methods here; any endpoint may append too (the ``events`` endpoint
moves the entries to a file).  Entries:

========== ==============================================================================
kind       fields
========== ==============================================================================
write      ``source`` (``modbus``, ``opcua``, ``control``), ``tag``, ``value``
can_cmd    ``signal``, ``value``: a CAN command signal whose decoded value changed
uds        ``sid``, ``did``, ``routine``, ``sub`` (None where the service has none),
           ``response``: the first byte of the first immediate response (None: none)
event      ``name``: ``plc_mode:<MODE>``, ``plc_fault:<FAULT>``, ``at_speed``,
           ``gear:<g>``, ``tcu_timeout``
========== ==============================================================================

Nothing is computed when nothing changes: a cycle without commands compares a few values.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any

from bench_server.plc.program import ST_AT_SPEED

if TYPE_CHECKING:
    from bench_server.plant.ports import PlantOutputs
    from bench_server.station.station import Station

#: the entries kept when nobody takes them (the oldest are dropped first)
MAXLEN = 200_000
#: services whose second byte is a sub-function (its suppress bit cleared)
_SUB = frozenset((0x10, 0x11, 0x19, 0x27, 0x28, 0x31, 0x3E, 0x85))
#: services whose bytes 1-2 are a data identifier
_DID = frozenset((0x22, 0x2E, 0x2F))


def uds_fields(payload: bytes, responses: list[bytes]) -> dict[str, Any]:
    """Return the audit fields of one UDS request and its immediate responses."""
    sid = payload[0] if payload else None
    did = int.from_bytes(payload[1:3], "big") if sid in _DID and len(payload) >= 3 else None
    sub = payload[1] & 0x7F if sid in _SUB and len(payload) >= 2 else None
    if sid == 0x2F and len(payload) >= 4:  # IO control: the control parameter
        sub = payload[3]
    routine = int.from_bytes(payload[2:4], "big") if sid == 0x31 and len(payload) >= 4 else None
    first = responses[0][0] if responses and responses[0] else None
    return {"sid": sid, "did": did, "routine": routine, "sub": sub, "response": first}


class Trail(deque[tuple[float, str, dict[str, Any]]]):
    """The audit entries of one station, and what the station's edges were last cycle."""

    def __init__(self, station: Station) -> None:
        """Start empty; the station's present state raises no event."""
        super().__init__(maxlen=MAXLEN)
        self._st = station
        self._mode = station.plc.mode
        self._fault = station.plc.fault
        self._gear = station.tcu.gear
        self._timed_out = station.tcu.timed_out
        self._at_speed = False
        self._cmd: dict[str, float] = {}

    def write(self, t_s: float, source: str, tag: str, value: float | bool) -> None:
        """Log a PLC command written."""
        self.append((t_s, "write", {"source": source, "tag": tag, "value": value}))

    def uds(self, t_s: float, payload: bytes, responses: list[bytes]) -> list[bytes]:
        """Log a UDS request answered with ``responses``; return them."""
        self.append((t_s, "uds", uds_fields(payload, responses)))
        return responses

    def step(self, t_s: float, command: dict[str, float] | None, plc_view: Any) -> None:
        """After the PLC scan and the TCU step: changed CAN commands, then the bench's events.

        :param command: the CAN matrix's decoded command of this cycle (None: not fresh; a
            command after a gap is compared with the last one that was).
        :param plc_view: the plant outputs the PLC scanned (None before the first cycle).
        """
        if command is not None and command != self._cmd:
            prev = self._cmd
            for name, v in command.items():
                if prev.get(name) != v:
                    self.append((t_s, "can_cmd", {"signal": name, "value": v}))
            self._cmd = command
        st = self._st
        plc, tcu = st.plc, st.tcu
        if plc.mode != self._mode:
            self._mode = plc.mode
            self.event(t_s, f"plc_mode:{plc.mode.name}")
        if plc.fault != self._fault:
            self._fault = plc.fault
            self.event(t_s, f"plc_fault:{plc.fault.name}")
        at_speed = self._at_speed_now(plc_view)
        if at_speed != self._at_speed:
            self._at_speed = at_speed
            if at_speed:
                self.event(t_s, "at_speed")
        if tcu.gear != self._gear:
            self._gear = tcu.gear
            self.event(t_s, f"gear:{tcu.gear}")
        if tcu.timed_out != self._timed_out:
            self._timed_out = tcu.timed_out
            if tcu.timed_out:
                self.event(t_s, "tcu_timeout")

    def _at_speed_now(self, view: PlantOutputs | None) -> bool:
        """Return the PLC's at-speed bit, as its status word gives it."""
        st = self._st
        return bool(st.plc.status_word(st.plc_in, view) & ST_AT_SPEED)

    def event(self, t_s: float, name: str) -> None:
        """Log an event the bench raised."""
        self.append((t_s, "event", {"name": name}))
