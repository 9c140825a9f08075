"""The NRC order of ISO 14229-1:2013 section 7.5 (figures 5 and 6), step by step, per service.

Each case is a request that fails at one step of the general checks and, wherever the
request allows it, at later steps too; the answer is the NRC of the first failing step.
The expectations come from the standard's order and the server's rules (README "UDS"):

1. SID supported ............................................... 0x11
2. SID supported in the active session (27, 2F, 31: extended/EOL; 2E: EOL) 0x7F
3. SID security check (2E, 2F, 31 need the unlock) ................ 0x33
4. minimum length of a service with a sub-function (SID + byte) .... 0x13
5. sub-function supported ...................................... 0x12
6. sub-function supported in the active session (10 40: not from default) 0x7E
7. sub-function security check (none of this server's: unit-tested below) 0x33
8. sub-function request sequence (27 02 only after a seed) ......... 0x24
9. total length of the request ................................. 0x13
10. the service's own checks: identifiers 0x31, data length 0x13, conditions 0x22,
    sequences on an identifier 0x24, key 0x35 ...

A negative response is never suppressed (suppressPosRspMsgIndicationBit only suppresses a
positive one), and 0x19's sub-function byte has no suppress bit here (19 81 -> 0x12).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.ecu.uds.checks import Service, SubFunction, exactly, first_failure
from bench_server.ecu.uds.codes import Nrc, Session
from tests.ecu.conftest import enter

if TYPE_CHECKING:
    from bench_server.ecu.tcu import Tcu
    from bench_server.ecu.uds.server import UdsServer

VIN = "57 44 44 32 30 35 30 30 30 31 41 39 39 39 39 39 39"  # WDD2050001A999999

# case: (state, request, response), bytes in hex
CASES = {
    # 1: 0x11 before anything, in every state
    "1 unknown SID alone": ("default", "23", "7f 23 11"),
    "1 unknown SID, unlocked EOL": ("eol-unlocked", "85 01", "7f 85 11"),
    "1 unknown SID with a sub-function": ("extended-unlocked", "28 7f 01", "7f 28 11"),
    # 2: 0x7F before security, length, sub-function and identifiers
    "2 27 alone in default": ("default", "27", "7f 27 7f"),
    "2 27 unknown sub-function in default": ("default", "27 05", "7f 27 7f"),
    "2 27 long requestSeed in default": ("default", "27 01 00", "7f 27 7f"),
    "2 2E alone in default": ("default", "2e", "7f 2e 7f"),
    "2 2E short in default": ("default", "2e f1 90", "7f 2e 7f"),
    "2 2E short in extended": ("extended-locked", "2e f1 90", "7f 2e 7f"),
    "2 2E unlocked in extended": ("extended-unlocked", "2e f1 90 " + VIN, "7f 2e 7f"),
    "2 2F alone in default": ("default", "2f", "7f 2f 7f"),
    "2 2F unknown DID in default": ("default", "2f 02 99 03 00 01", "7f 2f 7f"),
    "2 31 alone in default": ("default", "31", "7f 31 7f"),
    "2 31 unknown sub-function in default": ("default", "31 04", "7f 31 7f"),
    "2 31 unknown RID in default": ("default", "31 01 09 99", "7f 31 7f"),
    # 3: 0x33 (the whole service needs the unlock) before length, sub-function, identifiers
    "3 2E alone": ("eol-locked", "2e", "7f 2e 33"),
    "3 2E short": ("eol-locked", "2e f1 90", "7f 2e 33"),
    "3 2E read-only DID": ("eol-locked", "2e f1 89 " + VIN, "7f 2e 33"),
    "3 2F alone": ("extended-locked", "2f", "7f 2f 33"),
    "3 2F unknown DID": ("eol-locked", "2f 02 99 03 00 01", "7f 2f 33"),
    "3 2F unknown parameter": ("extended-locked", "2f 02 01 07", "7f 2f 33"),
    "3 31 alone": ("extended-locked", "31", "7f 31 33"),
    "3 31 no RID": ("extended-locked", "31 01", "7f 31 33"),
    "3 31 unknown sub-function": ("eol-locked", "31 04 02 01", "7f 31 33"),
    "3 31 unknown RID": ("extended-locked", "31 01 09 99", "7f 31 33"),
    "3 31 results before start": ("eol-locked", "31 03 02 01", "7f 31 33"),
    # 4: SID + sub-function byte at least
    "4 10 alone": ("default", "10", "7f 10 13"),
    "4 11 alone": ("extended-locked", "11", "7f 11 13"),
    "4 27 alone in extended": ("extended-locked", "27", "7f 27 13"),
    "4 27 alone in EOL": ("eol-unlocked", "27", "7f 27 13"),
    "4 31 alone, unlocked": ("extended-unlocked", "31", "7f 31 13"),
    "4 19 alone": ("default", "19", "7f 19 13"),
    "4 3E alone": ("eol-locked", "3e", "7f 3e 13"),
    # 5: sub-function supported, before its session and the total length
    "5 10 programming session": ("default", "10 02", "7f 10 12"),
    "5 10 unknown session, long": ("extended-unlocked", "10 05 00", "7f 10 12"),
    "5 10 unknown session, suppress bit": ("default", "10 85", "7f 10 12"),
    "5 11 key-off-on reset": ("default", "11 02", "7f 11 12"),
    "5 11 unknown reset, long": ("default", "11 00 00", "7f 11 12"),
    "5 27 unknown level": ("extended-locked", "27 05", "7f 27 12"),
    "5 27 sendKey of level 2, short": ("extended-locked", "27 04 00", "7f 27 12"),
    "5 27 sub-function 0": ("eol-locked", "27 00", "7f 27 12"),
    "5 31 unknown type, short": ("extended-unlocked", "31 04", "7f 31 12"),
    "5 31 type 0": ("eol-unlocked", "31 00 02 01", "7f 31 12"),
    "5 19 unknown report, short": ("default", "19 0a", "7f 19 12"),
    "5 19 no suppress bit": ("default", "19 81 08", "7f 19 12"),
    "5 3E unknown, long": ("default", "3e 01 00", "7f 3e 12"),
    "5 3E unknown with suppress bit": ("extended-locked", "3e 81", "7f 3e 12"),
    # 6: sub-function in the active session, before the total length
    "6 10 EOL from default": ("default", "10 40", "7f 10 7e"),
    "6 10 EOL from default, long": ("default", "10 40 00", "7f 10 7e"),
    "6 10 EOL from default, suppress bit": ("default", "10 c0", "7f 10 7e"),
    # 8: sendKey only after requestSeed, before the key's length
    "8 27 sendKey without key": ("extended-locked", "27 02", "7f 27 24"),
    "8 27 sendKey before seed": ("extended-locked", "27 02 00 00 00 00", "7f 27 24"),
    "8 27 sendKey before seed, long": ("eol-locked", "27 02 01 02 03 04 05", "7f 27 24"),
    "8 27 sendKey before seed, suppress bit": ("extended-locked", "27 82 01 02", "7f 27 24"),
    # 9: total length of the request
    "9 10 long": ("default", "10 03 00", "7f 10 13"),
    "9 10 long, suppress bit": ("default", "10 83 00", "7f 10 13"),
    "9 11 long": ("default", "11 01 00", "7f 11 13"),
    "9 27 requestSeed long": ("extended-locked", "27 01 00", "7f 27 13"),
    "9 22 alone": ("default", "22", "7f 22 13"),
    "9 22 half a DID": ("default", "22 f1", "7f 22 13"),
    "9 22 unknown DID and a half": ("eol-unlocked", "22 12 34 56", "7f 22 13"),
    "9 22 VIN and a half": ("default", "22 f1 90 01", "7f 22 13"),
    "9 2E no data": ("eol-unlocked", "2e f1 90", "7f 2e 13"),
    "9 2E half a DID": ("eol-unlocked", "2e 12", "7f 2e 13"),
    "9 2F no parameter": ("extended-unlocked", "2f 02 01", "7f 2f 13"),
    "9 2F unknown DID, no parameter": ("eol-unlocked", "2f 99 99", "7f 2f 13"),
    "9 31 no RID": ("extended-unlocked", "31 01", "7f 31 13"),
    "9 31 half an unknown RID": ("extended-unlocked", "31 03 09", "7f 31 13"),
    "9 31 stop, half a RID": ("eol-unlocked", "31 02 02", "7f 31 13"),
    "9 19 no mask": ("default", "19 01", "7f 19 13"),
    "9 19 long": ("eol-locked", "19 02 08 00", "7f 19 13"),
    "9 14 short unknown group": ("default", "14 12", "7f 14 13"),
    "9 14 long": ("default", "14 ff ff ff 00", "7f 14 13"),
    "9 3E long": ("default", "3e 00 00", "7f 3e 13"),
    "9 3E long, suppress bit": ("extended-unlocked", "3e 80 00", "7f 3e 13"),
    # 10: the service's own checks
    "10 22 unknown DID": ("default", "22 12 34", "7f 22 31"),
    "10 22 one unknown DID of two": ("default", "22 f1 90 12 34", "7f 22 31"),
    "10 2E read-only DID": ("eol-unlocked", "2e f1 89 " + VIN, "7f 2e 31"),
    "10 2E unknown DID, 1 byte": ("eol-unlocked", "2e 12 34 41", "7f 2e 31"),
    "10 2E VIN of 16": ("eol-unlocked", "2e f1 90 " + VIN[3:], "7f 2e 13"),
    "10 2E serial not printable": ("eol-unlocked", "2e f1 8c 01 02", "7f 2e 31"),
    "10 2F unknown DID": ("extended-unlocked", "2f 02 99 03 00 01", "7f 2f 31"),
    "10 2F unknown parameter": ("extended-unlocked", "2f 02 01 07", "7f 2f 31"),
    "10 2F adjustment short": ("eol-unlocked", "2f 02 01 03 01", "7f 2f 13"),
    "10 2F return control long": ("extended-unlocked", "2f 02 01 00 00", "7f 2f 13"),
    "10 2F 65 bar": ("extended-unlocked", "2f 02 01 03 ff ff", "7f 2f 31"),
    "10 31 unknown RID": ("extended-unlocked", "31 01 09 99", "7f 31 31"),
    "10 31 unknown RID before sequence": ("extended-unlocked", "31 03 09 99", "7f 31 31"),
    "10 31 results before start": ("extended-unlocked", "31 03 02 01", "7f 31 24"),
    "10 31 stop, nothing running": ("eol-unlocked", "31 02 02 02", "7f 31 24"),
    "10 31 plateau without element": ("extended-unlocked", "31 01 02 02", "7f 31 13"),
    "10 31 plateau, no such element": ("extended-unlocked", "31 01 02 02 63", "7f 31 31"),
    "10 31 shift, not in 3rd": ("extended-unlocked", "31 01 02 01 03 04 00 fa", "7f 31 22"),
    "10 14 unknown group": ("default", "14 ff ff fe", "7f 14 31"),
}


def h(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.mark.parametrize("case", CASES)
def test_first_failing_step_answers(uds: UdsServer, tcu: Tcu, case: str) -> None:
    state, request, response = CASES[case]
    enter(uds, state)
    before = (uds.session, uds.unlocked, tcu.vin, tcu.serial, uds.resets)
    assert uds.request(h(request), 0.0) == [h(response)]
    # refused means not done: no session change, reset, write, IO override or routine
    assert (uds.session, uds.unlocked, tcu.vin, tcu.serial, uds.resets) == before
    assert tcu.overrides == {}
    assert uds.routine is None


def test_every_step_and_service_is_covered() -> None:
    """Each step has a case for each service that can fail there (7: none can, see below)."""
    can_fail = {
        "1": {"23", "85", "28"},
        "2": {"27", "2e", "2f", "31"},
        "3": {"2e", "2f", "31"},
        "4": {"10", "11", "27", "31", "19", "3e"},
        "5": {"10", "11", "27", "31", "19", "3e"},
        "6": {"10"},
        "8": {"27"},
        "9": {"10", "11", "27", "22", "2e", "2f", "31", "19", "14", "3e"},
        "10": {"22", "2e", "2f", "31", "14"},
    }
    covered: dict[str, set[str]] = {}
    for case, (_, request, _) in CASES.items():
        covered.setdefault(case.split()[0], set()).add(request[:2])
    assert covered == can_fail


def test_sendkey_length_once_a_seed_is_out(uds: UdsServer) -> None:
    """With a seed, 27 02 passes the sequence check: the key's length (0x13), then the key."""
    enter(uds, "extended-locked")
    seed = uds.request(h("27 01"), 0.0)[0]
    assert seed[:2] == h("67 01")
    assert uds.request(h("27 02 01 02"), 0.0) == [h("7f 27 13")]
    assert uds.request(h("27 02 01 02 03 04 05"), 0.0) == [h("7f 27 13")]
    wrong = (int.from_bytes(seed[2:], "big") ^ uds.p.key_mask ^ 1).to_bytes(4, "big")
    assert uds.request(h("27 02") + wrong, 0.0) == [h("7f 27 35")]  # the seed was still valid
    assert uds.request(h("27 02") + wrong, 0.0) == [h("7f 27 24")]  # and is used up now


def test_suppress_bit_only_suppresses_positive_answers(uds: UdsServer, tcu: Tcu) -> None:
    assert uds.request(h("10 83"), 0.0) == []
    assert uds.session == Session.EXTENDED
    seed = int.from_bytes(uds.request(h("27 01"), 0.0)[0][2:], "big")
    key = (seed ^ uds.p.key_mask).to_bytes(4, "big")
    assert uds.request(h("27 82") + key, 0.0) == []  # unlocked, silently
    assert uds.unlocked
    assert uds.request(h("27 81"), 0.0) == []  # already unlocked: the zero seed, suppressed
    assert uds.request(h("3e 80"), 0.0) == []
    k27 = tcu.p.elements.index("K27")
    # a start that answers 0x78 sends its final response whatever the bit says (ISO 14229-1)
    assert uds.request(h("31 81 02 02") + bytes((k27,)), 0.0) == [h("7f 31 78")]
    assert uds.poll(4.0, None)[0][:4] == h("71 01 02 02")
    assert uds.request(h("31 83 02 02"), 4.0) == []  # the results, suppressed
    assert uds.request(h("31 03 02 02"), 4.0)[0][:4] == h("71 03 02 02")
    assert uds.request(h("11 81"), 4.0) == []
    assert (uds.session, uds.resets) == (Session.DEFAULT, 1)


def test_running_routine_answers_22_first(uds: UdsServer, tcu: Tcu) -> None:
    """A manufacturer-specific check (figure 5) before the general ones; 0x3E passes."""
    enter(uds, "extended-unlocked")
    k27 = tcu.p.elements.index("K27")
    assert uds.request(h("31 01 02 02") + bytes((k27,)), 0.0) == [h("7f 31 78")]
    assert uds.request(h("27"), 0.1) == [h("7f 27 22")]
    assert uds.request(h("22 12 34 56"), 0.1) == [h("7f 22 22")]
    assert uds.request(h("3e 00 00"), 0.1) == [h("7f 3e 13")]
    assert uds.request(h("3e 00"), 0.1) == [h("7e 00")]


class _State:
    def __init__(self, session: Session, unlocked: bool, in_sequence: bool = True) -> None:
        self.session, self.unlocked, self._seq = session, unlocked, in_sequence

    def in_sequence(self, sid: int, sub: int) -> bool:
        return self._seq


def test_sub_function_security_comes_after_its_session_and_before_its_sequence() -> None:
    """Steps 5 to 9 on a synthetic service (no sub-function of this TCU needs the unlock)."""
    only_extended = frozenset({Session.EXTENDED})
    sub = SubFunction(exactly(3), sessions=only_extended, secured=True, sequenced=True)
    service = Service(sub_functions={0x01: sub})
    locked = _State(Session.EXTENDED, unlocked=False, in_sequence=False)
    default = _State(Session.DEFAULT, unlocked=False, in_sequence=False)
    unlocked = _State(Session.EXTENDED, unlocked=True, in_sequence=False)
    ready = _State(Session.EXTENDED, unlocked=True)
    assert first_failure(service, h("aa 02"), default) == Nrc.SUB_FUNCTION_NOT_SUPPORTED
    assert first_failure(service, h("aa 01"), default) == (
        Nrc.SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION
    )
    assert first_failure(service, h("aa 81"), locked) == Nrc.SECURITY_ACCESS_DENIED
    assert first_failure(service, h("aa 01"), unlocked) == Nrc.REQUEST_SEQUENCE_ERROR
    assert first_failure(service, h("aa 01"), ready) == (
        Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT
    )
    assert first_failure(service, h("aa 01 00"), ready) is None
    assert first_failure(None, h("aa"), ready) == Nrc.SERVICE_NOT_SUPPORTED


def test_every_described_service_has_a_handler() -> None:
    """The checks' table and the dispatch table name the same SIDs (no KeyError after checks)."""
    from bench_server.ecu.uds import server

    assert set(server.SERVICES) == set(server._HANDLERS)
