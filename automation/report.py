"""Verdicts: steps and procedures, as JSON and as JUnit XML.

Each procedure also carries the communication's recoveries while it ran (``comms``: Modbus
reconnects and retries, UDS timeouts and retries; :class:`automation.bench.Comms`), in JSON
per procedure and summed for the run, in JUnit as the suite's properties. A heartbeat retry
counts for the procedure running at the time. They are no verdict: a run that needed a
retry and then measured its values passes.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pathlib import Path


@dataclass
class Step:
    """One measured value against its limits."""

    name: str
    value: float | None
    low: float | None
    high: float | None
    unit: str = ""
    message: str = ""

    @property
    def passed(self) -> bool:
        """Within the limits (a missing value fails)."""
        v = self.value
        if v is None or not math.isfinite(v):
            return False
        return (self.low is None or v >= self.low) and (self.high is None or v <= self.high)


@dataclass
class Procedure:
    """The steps of one procedure, or the error that stopped it."""

    name: str
    steps: list[Step] = field(default_factory=list)
    error: str | None = None
    duration_s: float = 0.0
    #: counter -> recoveries while the procedure ran (``automation.bench.COMMS_FIELDS``)
    comms: dict[str, int] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Every step passed and nothing went wrong."""
        return self.error is None and bool(self.steps) and all(s.passed for s in self.steps)


def as_dict(results: list[Procedure]) -> dict[str, object]:
    """Return the results as one JSON-able object."""
    total: dict[str, int] = {}
    for p in results:
        for k, v in p.comms.items():
            total[k] = total.get(k, 0) + v
    return {
        "passed": all(p.passed for p in results),
        "comms": total,
        "procedures": [
            {
                "name": p.name,
                "passed": p.passed,
                "error": p.error,
                "duration_s": round(p.duration_s, 3),
                "comms": dict(p.comms),
                "steps": [{**asdict(s), "passed": s.passed} for s in p.steps],
            }
            for p in results
        ],
    }


def write_json(results: list[Procedure], path: Path) -> None:
    """Write the results as JSON."""
    path.write_text(json.dumps(as_dict(results), indent=2) + "\n")


def write_junit(results: list[Procedure], path: Path, suite: str = "eol") -> None:
    """Write JUnit XML: a test suite per procedure, a test case per step."""
    root = ET.Element("testsuites", name=suite)
    for p in results:
        fails = sum(not s.passed for s in p.steps) + (p.error is not None)
        ts = ET.SubElement(
            root, "testsuite", name=p.name, tests=str(max(1, len(p.steps))),
            failures=str(fails), time=f"{p.duration_s:.3f}",
        )  # fmt: skip
        if p.comms:
            props = ET.SubElement(ts, "properties")
            for k, v in p.comms.items():
                ET.SubElement(props, "property", name=k, value=str(v))
        if p.error is not None:
            case = ET.SubElement(ts, "testcase", classname=p.name, name="procedure")
            ET.SubElement(case, "error", message=p.error)
        for s in p.steps:
            case = ET.SubElement(ts, "testcase", classname=p.name, name=s.name)
            if not s.passed:
                ET.SubElement(
                    case, "failure",
                    message=f"{s.value} {s.unit} not in [{s.low}, {s.high}] {s.message}".strip(),
                )  # fmt: skip
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
