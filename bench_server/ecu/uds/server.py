"""UDS server of the TCU: SID dispatch, session and security state, NRCs (sans-I/O).

``request(payload, now_s)`` returns the responses to send at once (none when suppressed, a
final response, or ``7F sid 78`` for a long routine).  ``poll(now_s, plant)`` advances a
running routine and returns what is due: repeated ``7F 31 78`` every ``pending_interval_s``
(below P2*) and the final response when the routine is done.  It also applies the S3
timeout: ``s3_timeout_s`` without a request in a non-default session returns to the default
session, relocks and hands IO control back to the ECU.

Services: 0x10 (default 01, extended 03, EOL 40; EOL only from extended), 0x11 (01 hard,
03 soft), 0x27 (01/02, key = seed XOR key_mask), 0x22, 0x2E (VIN and serial, EOL session and
unlocked), 0x2F (element pressure 0x0201.., extended/EOL and unlocked), 0x31 (0x0201 overlap
shift, 0x0202 return-spring plateau, 0x0203 park lock test; extended/EOL and unlocked),
0x19 (01, 02), 0x14 (group FFFFFF), 0x3E.

NRC order (ISO 14229-1:2013 figures 5 and 6): :data:`SERVICES` describes each SID and
sub-function (sessions, security, sequence, length) and ``checks.first_failure`` applies the
general checks in the standard's order before a handler runs; the handlers only add the
service-specific checks (identifiers, data, conditions).  A running
routine answers 0x22 to everything but 0x3E first (a manufacturer-specific check, figure 5).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

from bench_server.ecu.dtc import AVAILABILITY_MASK
from bench_server.ecu.uds.checks import Service, SubFunction, at_least, exactly, first_failure
from bench_server.ecu.uds.checks import identifiers as did_list
from bench_server.ecu.uds.codes import Nrc, Session, Sid, negative
from bench_server.ecu.uds.routines import (
    OverlapShiftRoutine,
    ParkRoutine,
    PlateauRoutine,
    RoutineError,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.ecu.tcu import Tcu
    from bench_server.plant.ports import PlantOutputs

DID_VIN, DID_SERIAL, DID_SW = 0xF190, 0xF18C, 0xF189
DID_SPEEDS, DID_PRESSURES, DID_STATES, DID_GEAR = 0x0101, 0x0102, 0x0103, 0x0104
DID_IO_BASE = 0x0201  # + element index: IO control of one element's pressure
RID_OVERLAP_SHIFT = 0x0201
RID_PLATEAU = 0x0202
RID_PARK = 0x0203
Routine = OverlapShiftRoutine | PlateauRoutine | ParkRoutine
ROUTINES: dict[int, type[Routine]] = {
    RID_OVERLAP_SHIFT: OverlapShiftRoutine,
    RID_PLATEAU: PlateauRoutine,
    RID_PARK: ParkRoutine,
}
STATES = {"S1": 1, "S2": 2, "S3": 3, "S4": 4}
_NOT_DEFAULT = frozenset({Session.EXTENDED, Session.EOL})
_ONE = SubFunction(exactly(2))  # a sub-function with no parameters
_RID = SubFunction(at_least(4))  # routineControlType + routineIdentifier (+ options)
#: every supported SID: sessions, security and sub-functions (the general checks' data)
SERVICES: dict[int, Service] = {
    Sid.DIAGNOSTIC_SESSION_CONTROL: Service(
        sub_functions={
            Session.DEFAULT: _ONE,
            Session.EXTENDED: _ONE,
            Session.EOL: SubFunction(exactly(2), sessions=_NOT_DEFAULT),
        }
    ),
    Sid.ECU_RESET: Service(sub_functions={0x01: _ONE, 0x03: _ONE}),  # hard, soft
    Sid.SECURITY_ACCESS: Service(
        sessions=_NOT_DEFAULT,
        sub_functions={  # requestSeed, sendKey (only after a seed)
            0x01: _ONE,
            0x02: SubFunction(exactly(6), sequenced=True),
        },
    ),
    Sid.READ_DATA_BY_IDENTIFIER: Service(length=did_list),
    Sid.WRITE_DATA_BY_IDENTIFIER: Service(
        sessions=frozenset({Session.EOL}), secured=True, length=at_least(4)
    ),
    Sid.INPUT_OUTPUT_CONTROL_BY_IDENTIFIER: Service(
        sessions=_NOT_DEFAULT, secured=True, length=at_least(4)
    ),
    Sid.ROUTINE_CONTROL: Service(
        sessions=_NOT_DEFAULT, secured=True, sub_functions={0x01: _RID, 0x02: _RID, 0x03: _RID}
    ),
    # reportType has no suppress bit here: 0x81 is not a sub-function of this server
    Sid.READ_DTC_INFORMATION: Service(
        sub_functions={0x01: SubFunction(exactly(3)), 0x02: SubFunction(exactly(3))},
        suppress_bit=False,
    ),
    Sid.CLEAR_DIAGNOSTIC_INFORMATION: Service(length=exactly(4)),
    Sid.TESTER_PRESENT: Service(sub_functions={0x00: _ONE}),
}


@dataclass(frozen=True, slots=True)
class UdsParams:
    """Timing and security settings of the server."""

    p2_ms: int = 50
    p2_star_ms: int = 5000
    pending_interval_s: float = 2.0
    s3_timeout_s: float = 5.0
    key_mask: int = 0x5A3C_96E1
    seed_start: int = 0x1234_5678
    max_attempts: int = 3
    lockout_s: float = 10.0


class UdsServer:
    """Diagnostic server bound to one :class:`~bench_server.ecu.tcu.Tcu`."""

    def __init__(self, tcu: Tcu, params: UdsParams | None = None) -> None:
        """Start in the default session, locked."""
        self.tcu = tcu
        self.p = params or UdsParams()
        self.session = Session.DEFAULT
        self.unlocked = False
        self._seed: int | None = None
        self._seed_state = self.p.seed_start
        self._attempts = 0
        self._locked_until = -1.0
        self._last_request_s = 0.0
        self.routine: Routine | None = None
        self._routine_rid = 0
        self._results: dict[int, bytes] = {}
        self._next_pending_s = 0.0
        self.resets = 0

    # -- plumbing ---------------------------------------------------------------------
    def _default_session(self) -> None:
        self.session = Session.DEFAULT
        self.unlocked = False
        self._seed = None
        self.tcu.overrides.clear()
        self.tcu.park_override = None
        self.routine = None

    def request(self, payload: bytes, now_s: float) -> list[bytes]:
        """Handle one request; return the responses to send now."""
        if not payload:
            return []
        self._last_request_s = now_s
        sid = payload[0]
        if self.routine is not None and sid != Sid.TESTER_PRESENT:
            return [negative(sid, Nrc.CONDITIONS_NOT_CORRECT)]  # busy with a routine
        nrc = first_failure(SERVICES.get(sid), payload, self)
        if nrc is not None:
            return [negative(sid, nrc)]
        out = _HANDLERS[sid](self, payload, now_s)
        return [] if out is None else [out]

    def in_sequence(self, sid: int, sub: int) -> bool:
        """Figure 6's sequence check: sendKey (27 02) only after a requestSeed."""
        return not (sid == Sid.SECURITY_ACCESS and sub == 0x02 and self._seed is None)

    def poll(self, now_s: float, plant: PlantOutputs | None) -> list[bytes]:
        """Advance the routine; return due responses; apply the S3 timeout."""
        out: list[bytes] = []
        if self.routine is not None:
            result = self.routine.step(now_s, plant)
            if result is not None:
                out.append(result)
                self.routine = None
                self._last_request_s = now_s
            elif now_s >= self._next_pending_s:
                out.append(negative(Sid.ROUTINE_CONTROL, Nrc.RESPONSE_PENDING))
                self._next_pending_s = now_s + self.p.pending_interval_s
        elif self.session != Session.DEFAULT and now_s - self._last_request_s > self.p.s3_timeout_s:
            self._default_session()
        return out

    # -- services ---------------------------------------------------------------------
    def _session_control(self, req: bytes, now_s: float) -> bytes | None:
        sub, suppress = req[1] & 0x7F, req[1] & 0x80
        target = Session(sub)
        if target == Session.DEFAULT:
            self._default_session()
        else:
            self.session = target
            self.unlocked = False
            self._seed = None
        if suppress:
            return None
        return bytes((0x50, sub)) + struct.pack(">HH", self.p.p2_ms, self.p.p2_star_ms // 10)

    def _ecu_reset(self, req: bytes, now_s: float) -> bytes | None:
        sub, suppress = req[1] & 0x7F, req[1] & 0x80
        self._default_session()
        self.resets += 1
        return None if suppress else bytes((0x51, sub))

    def _security(self, req: bytes, now_s: float) -> bytes | None:
        sid, suppress = req[0], req[1] & 0x80
        if req[1] & 0x7F == 0x01:
            if now_s < self._locked_until:
                return negative(sid, Nrc.REQUIRED_TIME_DELAY_NOT_EXPIRED)
            seed = 0  # already unlocked: a zero seed
            if not self.unlocked:
                self._seed_state = (self._seed_state * 1_103_515_245 + 12_345) & 0xFFFF_FFFF
                seed = self._seed = self._seed_state or 1
            return None if suppress else bytes((0x67, 0x01)) + seed.to_bytes(4, "big")
        assert self._seed is not None  # the sequence check (figure 6) came first
        key = int.from_bytes(req[2:6], "big")
        if key != self._seed ^ self.p.key_mask:
            self._attempts += 1
            self._seed = None
            if self._attempts >= self.p.max_attempts:
                self._attempts = 0
                self._locked_until = now_s + self.p.lockout_s
                return negative(sid, Nrc.EXCEEDED_NUMBER_OF_ATTEMPTS)
            return negative(sid, Nrc.INVALID_KEY)
        self.unlocked = True
        self._seed = None
        self._attempts = 0
        return None if suppress else bytes((0x67, 0x02))

    def _did_value(self, did: int) -> bytes | None:
        t = self.tcu
        if did == DID_VIN:
            return t.vin.encode("ascii")
        if did == DID_SERIAL:
            return t.serial.encode("ascii")
        if did == DID_SW:
            return t.p.sw_version.encode("ascii")
        out = t.last_plant
        if did == DID_SPEEDS:
            w_in, w_out = (out.w_in_rad_s, out.w_out_rad_s) if out else (0.0, 0.0)
            return struct.pack(">ii", round(w_in * 1000), round(w_out * 1000))  # mrad/s
        if did == DID_PRESSURES:
            ps = out.pressures_bar if out else (0.0,) * len(t.p.elements)
            return b"".join(struct.pack(">H", min(65535, round(v * 1000))) for v in ps)  # mbar
        if did == DID_STATES:
            sts = out.actuator_states if out else ("S1",) * len(t.p.elements)
            return bytes(STATES[s] for s in sts)
        if did == DID_GEAR:
            return t.gear.encode("ascii")
        return None

    def _read_did(self, req: bytes, now_s: float) -> bytes:
        out = bytearray((0x62,))
        for i in range(1, len(req), 2):
            did = int.from_bytes(req[i : i + 2], "big")
            value = self._did_value(did)
            if value is None:
                return negative(req[0], Nrc.REQUEST_OUT_OF_RANGE)
            out += did.to_bytes(2, "big") + value
        return bytes(out)

    def _write_did(self, req: bytes, now_s: float) -> bytes:
        sid = req[0]
        did = int.from_bytes(req[1:3], "big")
        if did not in (DID_VIN, DID_SERIAL):
            return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
        data = req[3:]
        if did == DID_VIN and len(data) != 17:
            return negative(sid, Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT)
        if not all(0x20 <= b < 0x7F for b in data) or len(data) > 32:
            return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
        if did == DID_VIN:
            self.tcu.vin = data.decode("ascii")
        else:
            self.tcu.serial = data.decode("ascii")
        return bytes((0x6E,)) + req[1:3]

    def _io_control(self, req: bytes, now_s: float) -> bytes:
        sid = req[0]
        did = int.from_bytes(req[1:3], "big")
        k = did - DID_IO_BASE
        names = self.tcu.p.elements
        if not 0 <= k < len(names):
            return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
        param = req[3]
        name = names[k]
        if param == 0x00:  # returnControlToECU
            if len(req) != 4:
                return negative(sid, Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT)
            self.tcu.overrides.pop(name, None)
        elif param == 0x03:  # shortTermAdjustment: uint16 mbar
            if len(req) != 6:
                return negative(sid, Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT)
            bar = int.from_bytes(req[4:6], "big") / 1000.0
            if bar > self.tcu.p.max_pressure_command_bar:
                return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
            self.tcu.overrides[name] = bar
        else:
            return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
        now_bar = self.tcu.commanded_bar()[k]
        return bytes((0x6F,)) + req[1:4] + struct.pack(">H", round(now_bar * 1000))

    def _routine(self, req: bytes, now_s: float) -> bytes | None:
        sid, sub, suppress = req[0], req[1] & 0x7F, req[1] & 0x80
        rid = int.from_bytes(req[2:4], "big")
        if rid not in ROUTINES:
            return negative(sid, Nrc.REQUEST_OUT_OF_RANGE)
        if sub == 0x03:
            if rid not in self._results:
                return negative(sid, Nrc.REQUEST_SEQUENCE_ERROR)
            return None if suppress else bytes((0x71, 0x03)) + req[2:4] + self._results[rid]
        if sub == 0x02:
            return negative(sid, Nrc.REQUEST_SEQUENCE_ERROR)  # nothing running to stop
        try:
            self.routine = ROUTINES[rid].start(self.tcu, req[4:], now_s)
        except RoutineError as err:
            return negative(sid, err.nrc)
        self._results.pop(rid, None)
        self._routine_rid = rid
        self.routine.on_done = self._store_result
        self._next_pending_s = now_s + self.p.pending_interval_s
        return negative(sid, Nrc.RESPONSE_PENDING)

    def _store_result(self, record: bytes) -> bytes:
        self._results[self._routine_rid] = record
        return bytes((0x71, 0x01)) + self._routine_rid.to_bytes(2, "big") + record

    def _read_dtc(self, req: bytes, now_s: float) -> bytes:
        sub = req[1]
        found = self.tcu.dtcs.matching(req[2])
        if sub == 0x01:
            return bytes((0x59, 0x01, AVAILABILITY_MASK, 0x01)) + struct.pack(">H", len(found))
        body = b"".join(code.to_bytes(3, "big") + bytes((st,)) for code, st in found)
        return bytes((0x59, 0x02, AVAILABILITY_MASK)) + body

    def _clear_dtc(self, req: bytes, now_s: float) -> bytes:
        if req[1:4] != b"\xff\xff\xff":
            return negative(req[0], Nrc.REQUEST_OUT_OF_RANGE)
        self.tcu.dtcs.clear()
        return bytes((0x54,))

    def _tester_present(self, req: bytes, now_s: float) -> bytes | None:
        return None if req[1] & 0x80 else bytes((0x7E, 0x00))


_HANDLERS: dict[int, Callable[[UdsServer, bytes, float], bytes | None]] = {
    Sid.DIAGNOSTIC_SESSION_CONTROL: UdsServer._session_control,
    Sid.ECU_RESET: UdsServer._ecu_reset,
    Sid.SECURITY_ACCESS: UdsServer._security,
    Sid.READ_DATA_BY_IDENTIFIER: UdsServer._read_did,
    Sid.WRITE_DATA_BY_IDENTIFIER: UdsServer._write_did,
    Sid.INPUT_OUTPUT_CONTROL_BY_IDENTIFIER: UdsServer._io_control,
    Sid.ROUTINE_CONTROL: UdsServer._routine,
    Sid.READ_DTC_INFORMATION: UdsServer._read_dtc,
    Sid.CLEAR_DIAGNOSTIC_INFORMATION: UdsServer._clear_dtc,
    Sid.TESTER_PRESENT: UdsServer._tester_present,
}
