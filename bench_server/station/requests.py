"""The station's control port: what a control client may ask, as plain typed values.

The control endpoint (:mod:`bench_server.io.control`) parses JSON into these
(:func:`bench_server.config.requests.parse_request` checks the fields) and the cycle applies
them with :meth:`bench_server.station.Station.apply`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Status:
    """Report the station's state."""

    cmd: str = "status"


@dataclass(frozen=True, slots=True)
class Pause:
    """Stop stepping the plant (the cycle and telemetry go on)."""

    cmd: str = "pause"


@dataclass(frozen=True, slots=True)
class Resume:
    """Step the plant again."""

    cmd: str = "resume"


@dataclass(frozen=True, slots=True)
class Reset:
    """Reset the plant to rest, or rolling in a gear."""

    cmd: str = "reset"
    gear: str | None = None
    output_speed_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class SetParam:
    """Set one command (a PLC command, a TCU pressure or the gear): see ``set_param``."""

    cmd: str = "set_param"
    name: str = ""
    value: float | bool | str = 0.0


@dataclass(frozen=True, slots=True)
class InjectFault:
    """Make the unit under test defective (``bench_server.plant.defects``); ``none`` heals it."""

    cmd: str = "inject_fault"
    fault: str = "none"
    element: str | None = None
    value: float | None = None


@dataclass(frozen=True, slots=True)
class CommFault:
    """Start a communication fault (applied by the fault layer, not the station)."""

    cmd: str = "comm_fault"
    fault: Any = None  # a bench_server.config.faults.FaultConfig


@dataclass(frozen=True, slots=True)
class CommClear:
    """End a communication fault by name (``*``: every one)."""

    cmd: str = "comm_clear"
    name: str = "*"


@dataclass(frozen=True, slots=True)
class Stop:
    """Stop the server cleanly."""

    cmd: str = "stop"


Request = Status | Pause | Resume | Reset | SetParam | InjectFault | CommFault | CommClear | Stop
