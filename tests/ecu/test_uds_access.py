"""UDS access rules, both sides: every service in every session, locked and unlocked.

The expected answer of each (service, session, security) cell is derived from the rule
(README "UDS", ``bench_server.ecu.uds.server``), not from the server's output:

* a SID served only in some sessions answers 0x7F elsewhere: 0x27, 0x2F and 0x31 need the
  extended or the EOL session, 0x2E (VIN, serial) the EOL session;
* 0x2E, 0x2F and 0x31 need security access level 1 (0x33 while locked, before any length,
  sub-function or identifier check: figure 5's SID security check);
* everything else is served in every session, locked or not.

The states are the five the server can be in: the default session is always locked (the
unlock needs a non-default session, and every session change relocks).  A second table
checks the ISO 14229-1:2013 NRC order (figures 5 and 6) on requests with two faults: 0x11,
then 0x7F, then the service's security (0x33: 0x2E, 0x2F and 0x31 need the unlock as a
whole), then for a sub-function the minimum length (0x13), 0x12, 0x7E and the sub-function's
sequence (0x24), then the total length (0x13), the identifier's checks (0x31), and the
service's own conditions and sequence (0x22, 0x24) last (test_uds_nrc_order.py: every step).
There is no programming session (0x10 0x02 -> 0x12), and a running routine answers 0x22 to
everything but 0x3E.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.ecu.uds.codes import Nrc
from tests.ecu.conftest import STATES, enter

if TYPE_CHECKING:
    from bench_server.ecu.tcu import Tcu
    from bench_server.ecu.uds.server import UdsServer

DEFAULT, EXTENDED, EOL = 0x01, 0x03, 0x40
ALL = frozenset({DEFAULT, EXTENDED, EOL})
#: the rule: the sessions a SID is served in, and the SIDs that need the unlock
SESSIONS = {0x10: ALL, 0x11: ALL, 0x14: ALL, 0x19: ALL, 0x22: ALL, 0x3E: ALL,
            0x27: {EXTENDED, EOL}, 0x2F: {EXTENDED, EOL}, 0x31: {EXTENDED, EOL},
            0x2E: {EOL}}  # fmt: skip
NEEDS_UNLOCK = {0x2E, 0x2F, 0x31}

VIN = b"WDD2050001A999999"
IO_DID = b"\x02\x01"  # 0x0201 + element 0: IO control of the first element's pressure
# one well-formed request per service and its positive answer (ISO 14229-1 formats)
SERVICES = {
    "10 extended session": (b"\x10\x03", b"\x50\x03\x00\x32\x01\xf4"),  # P2 50 ms, P2* 5 s
    "11 hard reset": (b"\x11\x01", b"\x51\x01"),
    "14 clear all DTCs": (b"\x14\xff\xff\xff", b"\x54"),
    "19 count confirmed DTCs": (b"\x19\x01\x08", b"\x59\x01\x7f\x01\x00\x00"),  # none yet
    "22 read VIN": (b"\x22\xf1\x90", None),  # positive: 62 F190 + the TCU's VIN
    "27 request seed": (b"\x27\x01", None),  # positive: a seed, or zeros when unlocked
    "2E write VIN": (b"\x2e\xf1\x90" + VIN, b"\x6e\xf1\x90"),
    "2F pressure 8 bar": (b"\x2f" + IO_DID + b"\x03\x1f\x40", b"\x6f" + IO_DID + b"\x03\x1f\x40"),
    "31 start plateau": (b"\x31\x01\x02\x02\x00", b"\x7f\x31\x78"),  # accepted, then pending
    "3E tester present": (b"\x3e\x00", b"\x7e\x00"),
}


def expected_refusal(sid: int, state: str) -> bytes | None:
    session, unlocked = STATES[state]
    if session not in SESSIONS[sid]:
        return bytes((0x7F, sid, Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION))
    if sid in NEEDS_UNLOCK and not unlocked:
        return bytes((0x7F, sid, Nrc.SECURITY_ACCESS_DENIED))
    return None


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("service", SERVICES)
def test_each_service_in_each_session_locked_and_unlocked(
    uds: UdsServer, tcu: Tcu, service: str, state: str
) -> None:
    request, positive = SERVICES[service]
    enter(uds, state)
    vin_before = tcu.vin
    refusal = expected_refusal(request[0], state)
    answer = uds.request(request, 0.0)
    assert len(answer) == 1
    if refusal is not None:
        assert answer[0] == refusal
        # refused means not done: the VIN, the IO overrides and the routine stay untouched
        assert tcu.vin == vin_before
        assert tcu.overrides == {}
        assert uds.routine is None
        return
    sid = request[0]
    if sid == 0x22:
        assert answer[0] == b"\x62\xf1\x90" + tcu.vin.encode("ascii")
    elif sid == 0x27 and STATES[state][1]:
        assert answer[0] == b"\x67\x01\x00\x00\x00\x00"  # already unlocked: zero seed
    elif sid == 0x27:
        assert answer[0][:2] == b"\x67\x01"
        assert len(answer[0]) == 6
        assert answer[0][2:] != b"\x00\x00\x00\x00"
        key = int.from_bytes(answer[0][2:], "big") ^ uds.p.key_mask  # a real seed: it unlocks
        assert uds.request(b"\x27\x02" + key.to_bytes(4, "big"), 0.0) == [b"\x67\x02"]
    else:
        assert answer[0] == positive
    if sid == 0x2E:
        assert tcu.vin == VIN.decode("ascii")
    if sid == 0x2F:
        assert tcu.overrides == {tcu.p.elements[0]: 8.0}
    if sid == 0x31:
        assert uds.routine is not None


@pytest.mark.parametrize("state", ["default", "extended-locked", "eol-locked"])
def test_eol_session_only_from_the_extended_one(uds: UdsServer, state: str) -> None:
    """0x10 0x40 is a sub-function not served from the default session (0x7E)."""
    enter(uds, state)
    answer = uds.request(b"\x10\x40", 0.0)
    if STATES[state][0] == DEFAULT:
        assert answer == [b"\x7f\x10\x7e"]
        assert uds.session == DEFAULT
    else:
        assert answer == [b"\x50\x40\x00\x32\x01\xf4"]
        assert uds.session == EOL


# (state, request with two faults, the NRC that comes first in ISO 14229-1 order)
ORDER = {
    "unknown SID before length": ("default", b"\x23", Nrc.SERVICE_NOT_SUPPORTED),
    "unknown SID before session": ("eol-unlocked", b"\x85\x01", Nrc.SERVICE_NOT_SUPPORTED),
    "27 session before length": ("default", b"\x27", Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION),
    "27 session before sub-function": (
        "default",
        b"\x27\x03",
        Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
    "27 sub-function": ("extended-locked", b"\x27\x03", Nrc.SUB_FUNCTION_NOT_SUPPORTED),
    "2E session before length": (
        "extended-unlocked",
        b"\x2e\xf1",
        Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
    "2E session before DID": (
        "extended-unlocked",
        b"\x2e\xf1\x89" + VIN,
        Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
    "2E security before length": ("eol-locked", b"\x2e\xf1", Nrc.SECURITY_ACCESS_DENIED),
    "2E security before DID": ("eol-locked", b"\x2e\xf1\x89" + VIN, Nrc.SECURITY_ACCESS_DENIED),
    "2E length before DID": (
        "eol-unlocked",
        b"\x2e\xf1\x89",
        Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT,
    ),
    "2E security before total length": (
        "eol-locked",
        b"\x2e\xf1\x90\x41",
        Nrc.SECURITY_ACCESS_DENIED,
    ),
    "2F session before length": (
        "default",
        b"\x2f\x02",
        Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
    "2F security before length": ("extended-locked", b"\x2f\x02", Nrc.SECURITY_ACCESS_DENIED),
    "2F security before DID": (
        "extended-locked",
        b"\x2f\x02\x99\x03\x00\x01",
        Nrc.SECURITY_ACCESS_DENIED,
    ),
    "2F length before DID": (
        "extended-unlocked",
        b"\x2f\x02\x99",
        Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT,
    ),
    "31 session before length": (
        "default",
        b"\x31\x01",
        Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
    "31 security before length": ("extended-locked", b"\x31\x01", Nrc.SECURITY_ACCESS_DENIED),
    "31 security before sub-function": (
        "extended-locked",
        b"\x31\x04\x02\x01",
        Nrc.SECURITY_ACCESS_DENIED,
    ),
    "31 security before RID": ("extended-locked", b"\x31\x01\x09\x99", Nrc.SECURITY_ACCESS_DENIED),
    "31 sub-function before length": (
        "extended-unlocked",
        b"\x31\x04",
        Nrc.SUB_FUNCTION_NOT_SUPPORTED,
    ),
    "31 security before conditions": (
        "extended-locked",
        b"\x31\x01\x02\x01\x03\x04\x00\xfa",
        Nrc.SECURITY_ACCESS_DENIED,
    ),
    "31 conditions once allowed": (  # the TCU is not in 3rd gear (no plant data yet)
        "extended-unlocked",
        b"\x31\x01\x02\x01\x03\x04\x00\xfa",
        Nrc.CONDITIONS_NOT_CORRECT,
    ),
    "31 security before sequence": (
        "extended-locked",
        b"\x31\x03\x02\x01",
        Nrc.SECURITY_ACCESS_DENIED,
    ),
    "31 sequence once allowed": ("eol-unlocked", b"\x31\x03\x02\x01", Nrc.REQUEST_SEQUENCE_ERROR),
    "10 sub-function in session before total length": (
        "default",
        b"\x10\x40\x00",
        Nrc.SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION,
    ),
}


@pytest.mark.parametrize("case", ORDER)
def test_nrc_order_follows_iso_14229(uds: UdsServer, tcu: Tcu, case: str) -> None:
    state, request, nrc = ORDER[case]
    enter(uds, state)
    vin_before = tcu.vin
    assert uds.request(request, 0.0) == [bytes((0x7F, request[0], nrc))]
    assert tcu.vin == vin_before
    assert tcu.overrides == {}


@pytest.mark.parametrize("state", STATES)
def test_no_programming_session(uds: UdsServer, state: str) -> None:
    """0x10 0x02 (programming) is not a session of this TCU: 0x12, the session stays."""
    enter(uds, state)
    assert uds.request(b"\x10\x02", 0.0) == [b"\x7f\x10\x12"]
    assert (uds.session, uds.unlocked) == STATES[state]


def test_a_running_routine_answers_0x22_to_all_but_tester_present(uds: UdsServer) -> None:
    enter(uds, "eol-unlocked")
    assert uds.request(SERVICES["31 start plateau"][0], 0.0) == [b"\x7f\x31\x78"]
    for request in (b"\x22\xf1\x90", b"\x10\x01", b"\x31\x01\x02\x02\x00"):
        assert uds.request(request, 0.0) == [bytes((0x7F, request[0], 0x22))]
    assert uds.request(b"\x3e\x00", 0.0) == [b"\x7e\x00"]
    assert uds.session == EOL
