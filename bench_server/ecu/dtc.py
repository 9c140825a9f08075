"""Diagnostic trouble codes with ISO 14229-1 status bits.

Status byte bits (ISO 14229-1 D.2): 0x01 testFailed, 0x02 testFailedThisOperationCycle,
0x04 pendingDTC, 0x08 confirmedDTC, 0x10 testNotCompletedSinceLastClear,
0x20 testFailedSinceLastClear, 0x40 testNotCompletedThisOperationCycle,
0x80 warningIndicatorRequested.  A failure sets 0x01|0x02|0x04|0x08|0x20 and clears the
"not completed" bits; a pass clears 0x01 only; ``clear`` resets to 0x50 (not completed).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

TEST_FAILED = 0x01
FAILED_THIS_CYCLE = 0x02
PENDING = 0x04
CONFIRMED = 0x08
NOT_COMPLETED_SINCE_CLEAR = 0x10
FAILED_SINCE_CLEAR = 0x20
NOT_COMPLETED_THIS_CYCLE = 0x40
AVAILABILITY_MASK = 0x7F  # bits this ECU supports (no warning lamp)
CLEARED = NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE


class Dtc(IntEnum):
    """DTCs of the TCU (3-byte codes)."""

    COMMAND_TIMEOUT = 0xC10087  # lost communication with the EOL automation
    RATIO_IMPLAUSIBLE = 0x073000  # gear ratio incorrect
    PRESSURE_OUT_OF_RANGE = 0x084000  # shift-element pressure deviates from its command


@dataclass
class DtcTable:
    """Status byte per DTC."""

    status: dict[Dtc, int]

    @classmethod
    def fresh(cls) -> DtcTable:
        """All DTCs cleared."""
        return cls({d: CLEARED for d in Dtc})

    def report(self, dtc: Dtc, failed: bool) -> None:
        """Record one test result."""
        s = self.status[dtc] & ~(NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE)
        if failed:
            s |= TEST_FAILED | FAILED_THIS_CYCLE | PENDING | CONFIRMED | FAILED_SINCE_CLEAR
        else:
            s &= ~TEST_FAILED
        self.status[dtc] = s

    def clear(self) -> None:
        """ClearDiagnosticInformation for all groups."""
        for d in self.status:
            self.status[d] = CLEARED

    def matching(self, mask: int) -> list[tuple[int, int]]:
        """``(code, status)`` of the DTCs whose status has a bit of ``mask`` set."""
        return [(int(d), s) for d, s in self.status.items() if s & mask & AVAILABILITY_MASK]
