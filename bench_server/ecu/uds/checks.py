"""The NRC check order of ISO 14229-1:2013 section 7.5, as data and one function (sans-I/O).

Each service the server supports is described by a :class:`Service` (and its sub-functions
by :class:`SubFunction`); :func:`first_failure` walks a request through the general checks
of figure 5 (every request) and figure 6 (requests with a sub-function parameter), in the
standard's order, and returns the first NRC, or ``None`` when the service's own handler may
take over:

1. SID supported ............................................. else 0x11
2. SID supported in the active session ......................... else 0x7F
3. SID security check (a service that needs the unlock) ........ else 0x33
   -- with a sub-function parameter (figure 6):
4. minimum length, SID + sub-function byte ..................... else 0x13
5. sub-function supported (ever, for the SID) .................. else 0x12
6. sub-function supported in the active session ................ else 0x7E
7. sub-function security check ................................. else 0x33
8. request sequence respected, for a sub-function subject to a
   sequence check (figure 6, key 2: e.g. SecurityAccess sendKey) else 0x24
   -- then the service-specific checks (figure 5, key 3):
9. total length of the request (service or sub-function) ....... else 0x13

After that the handler applies what only the service defines: identifiers (0x31), their
data lengths (0x13), conditions (0x22), sequences that depend on an identifier (0x24),
key and lockout (0x35, 0x36, 0x37).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from bench_server.ecu.uds.codes import Nrc, Session

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping


# -- length rules, on the whole request (SID included) ------------------------------
def exactly(n: int) -> Callable[[int], bool]:
    """Length rule: exactly ``n`` bytes."""
    return lambda k: k == n


def at_least(n: int) -> Callable[[int], bool]:
    """Length rule: ``n`` bytes or more."""
    return lambda k: k >= n


def any_length(k: int) -> bool:
    """Length rule: the SID alone or more."""
    return k >= 1


def identifiers(k: int) -> bool:
    """Length rule of 0x22: the SID and one or more 2-byte identifiers."""
    return k >= 3 and k % 2 == 1


class ServerState(Protocol):
    """What the checks read from the server."""

    session: Session
    unlocked: bool

    def in_sequence(self, sid: int, sub: int) -> bool:
        """Whether the sub-function ``sub`` of ``sid`` comes in a correct sequence now."""
        ...


@dataclass(frozen=True, slots=True)
class SubFunction:
    """One supported sub-function (bit 7 masked off when it is the suppress bit)."""

    length: Callable[[int], bool]
    sessions: frozenset[Session] | None = None  # None: every session
    secured: bool = False
    sequenced: bool = False  # subject to the figure-6 request sequence check (0x24)


@dataclass(frozen=True, slots=True)
class Service:
    """One supported SID."""

    sessions: frozenset[Session] | None = None  # None: every session
    secured: bool = False
    #: ``None``: no sub-function parameter; else the supported sub-functions
    sub_functions: Mapping[int, SubFunction] | None = None
    #: bit 7 of the sub-function byte is suppressPosRspMsgIndicationBit
    suppress_bit: bool = True
    #: total length rule of a service without a sub-function parameter
    length: Callable[[int], bool] = any_length

    def sub_function(self, req: bytes) -> int:
        """Return the sub-function value of a request (2 bytes or more)."""
        return req[1] & 0x7F if self.suppress_bit else req[1]


def _served(sessions: frozenset[Session] | None, session: Session) -> bool:
    return sessions is None or session in sessions


def first_failure(service: Service | None, req: bytes, state: ServerState) -> Nrc | None:
    """Return the NRC of the first general check ``req`` fails (ISO 14229-1 order), or None."""
    if service is None:
        return Nrc.SERVICE_NOT_SUPPORTED  # 1
    if not _served(service.sessions, state.session):
        return Nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION  # 2
    if service.secured and not state.unlocked:
        return Nrc.SECURITY_ACCESS_DENIED  # 3
    if service.sub_functions is None:
        ok = service.length(len(req))  # 9
        return None if ok else Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT
    if len(req) < 2:
        return Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT  # 4
    sub = service.sub_function(req)
    spec = service.sub_functions.get(sub)
    if spec is None:
        return Nrc.SUB_FUNCTION_NOT_SUPPORTED  # 5
    if not _served(spec.sessions, state.session):
        return Nrc.SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION  # 6
    if spec.secured and not state.unlocked:
        return Nrc.SECURITY_ACCESS_DENIED  # 7
    if spec.sequenced and not state.in_sequence(req[0], sub):
        return Nrc.REQUEST_SEQUENCE_ERROR  # 8
    if not spec.length(len(req)):
        return Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT  # 9
    return None
