"""What a client may know of the station without reaching into its parts.

The PLC's status-word bits by name, and the unit-under-test defect kinds with what each may
name and its default factor (for the HMI's tables and forms).
"""

from __future__ import annotations

from typing import Any

from bench_server.plant import defects
from bench_server.plc import program as plc

#: the PLC's status-word bits, by name
STATUS_BITS: dict[str, int] = {
    name: getattr(plc, f"ST_{name}")
    for name in ("READY", "RUNNING", "FAULT", "ESTOP", "GUARD", "PUMP", "HEARTBEAT", "AT_SPEED")
}


def defect_kinds(elements: tuple[str, ...]) -> list[dict[str, Any]]:
    """Return the defect kinds, each with the names it may take and its default factor."""
    out = []
    for kind, factor in defects.KINDS.items():
        if kind in defects.SENSOR_KINDS:
            targets: list[str] = list(defects.SENSORS)
        elif kind == "weak_park_spring":
            targets = ["park"]
        elif kind == "worn_pump":
            targets = ["pump"]
        else:
            targets = list(elements)
        out.append({"kind": kind, "element": True, "targets": targets, "value": factor})
    return out
