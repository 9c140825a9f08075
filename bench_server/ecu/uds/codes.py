"""Service identifiers and negative response codes (ISO 14229-1).

The ECU package imports no protocol library; a test checks these values against udsoncan's
``Response.Code`` and service classes.
"""

from __future__ import annotations

from enum import IntEnum


class Sid(IntEnum):
    """Request service identifiers."""

    DIAGNOSTIC_SESSION_CONTROL = 0x10
    ECU_RESET = 0x11
    CLEAR_DIAGNOSTIC_INFORMATION = 0x14
    READ_DTC_INFORMATION = 0x19
    READ_DATA_BY_IDENTIFIER = 0x22
    SECURITY_ACCESS = 0x27
    WRITE_DATA_BY_IDENTIFIER = 0x2E
    INPUT_OUTPUT_CONTROL_BY_IDENTIFIER = 0x2F
    ROUTINE_CONTROL = 0x31
    TESTER_PRESENT = 0x3E


class Nrc(IntEnum):
    """Negative response codes."""

    GENERAL_REJECT = 0x10
    SERVICE_NOT_SUPPORTED = 0x11
    SUB_FUNCTION_NOT_SUPPORTED = 0x12
    INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT = 0x13
    CONDITIONS_NOT_CORRECT = 0x22
    REQUEST_SEQUENCE_ERROR = 0x24
    REQUEST_OUT_OF_RANGE = 0x31
    SECURITY_ACCESS_DENIED = 0x33
    INVALID_KEY = 0x35
    EXCEEDED_NUMBER_OF_ATTEMPTS = 0x36
    REQUIRED_TIME_DELAY_NOT_EXPIRED = 0x37
    RESPONSE_PENDING = 0x78
    SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION = 0x7E
    SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION = 0x7F


class Session(IntEnum):
    """Diagnostic sessions of this TCU (0x40: manufacturer-specific EOL session)."""

    DEFAULT = 0x01
    EXTENDED = 0x03
    EOL = 0x40


def negative(sid: int, nrc: Nrc) -> bytes:
    """Encode a negative response ``7F sid nrc``."""
    return bytes((0x7F, sid & 0xFF, int(nrc)))
