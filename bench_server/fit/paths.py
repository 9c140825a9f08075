"""Parameter paths: where a calibrated value lives in the configuration or the transmission.

A path is dotted, with ``[i]`` for a table's entry, into one of two documents:

* the bench configuration (every field, defaults included): ``dynos.input.inertia_kg_m2``,
  ``friction_characteristic.elements.K27.mu[1]``;
* the transmission file, after ``transmission.``: ``transmission.actuator.t_gap_s``,
  ``transmission.shift_elements.K27.piston_area_m2``.

Two conveniences: ``...pt2.time_constant_s`` is ``1 / ...pt2.omega_rad_s``, and an element's
own friction characteristic (``friction_characteristic.elements.<E>``) that the configuration
does not have yet starts as a copy of the shared one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from bench_server.core.errors import BenchValueError

#: the prefix of a path into the transmission file
TRANSMISSION = "transmission"
_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
#: derived leaves: name -> (stored leaf, the stored value from the derived one)
DERIVED = {"time_constant_s": "omega_rad_s"}
_CHARACTERISTIC = ("mu_static", "speed_rad_s", "mu")


@dataclass(frozen=True, slots=True)
class Path:
    """A parsed parameter path.

    :param doc: ``"config"`` or ``"transmission"``.
    :param keys: the tables down to the leaf's table.
    :param leaf: the stored field; :param index: its entry (a table's), or None.
    :param reciprocal: the value is ``1 / stored`` (``time_constant_s``).
    """

    text: str
    doc: str
    keys: tuple[str, ...]
    leaf: str
    index: int | None
    reciprocal: bool


def parse(text: str) -> Path:
    """Parse ``text``; :raises BenchValueError: if it is not of the path form."""
    parts = text.split(".")
    doc = "config"
    if parts[0] == TRANSMISSION:
        doc, parts = TRANSMISSION, parts[1:]
    if not parts or parts == [""]:
        raise BenchValueError(f"{text!r} names no field")
    keys: list[str] = []
    index = None
    for i, part in enumerate(parts):
        m = _PART.match(part)
        if m is None:
            raise BenchValueError(f"{text!r}: {part!r} is not a field name (or name[i])")
        if m.group(2) is not None and i != len(parts) - 1:
            raise BenchValueError(f"{text!r}: only the last field can have an index")
        keys.append(m.group(1))
        if m.group(2) is not None:
            index = int(m.group(2))
    leaf = keys.pop()
    reciprocal = leaf in DERIVED
    if reciprocal:
        if index is not None:
            raise BenchValueError(f"{text!r}: {leaf} has no index")
        leaf = DERIVED[leaf]
    return Path(text, doc, tuple(keys), leaf, index, reciprocal)


def _table(doc: dict[str, Any], p: Path, create: bool) -> dict[str, Any]:
    node: Any = doc
    for depth, key in enumerate(p.keys):
        if not isinstance(node, dict):
            raise BenchValueError(f"{p.text}: {'.'.join(p.keys[:depth])} is not a table")
        if key not in node:
            own = p.keys[:depth] == ("friction_characteristic", "elements")
            if not (create and own):
                where = ".".join(p.keys[:depth]) or "the top level"
                raise BenchValueError(f"{p.text}: {where} has no field {key!r}")
            shared = doc["friction_characteristic"]
            node[key] = {
                k: list(shared[k]) if isinstance(shared[k], (list, tuple)) else shared[k]
                for k in _CHARACTERISTIC
            }
        node = node[key]
    if not isinstance(node, dict):
        raise BenchValueError(f"{p.text}: {'.'.join(p.keys)} is not a table")
    return node


def get(doc: dict[str, Any], p: Path) -> float:
    """Return the value at ``p`` in ``doc``.

    ``doc`` is a full dump: every field present; an element's own characteristic that is not
    there yet becomes a copy of the shared one.

    :raises BenchValueError: if there is no such field, or it is not a number.
    """
    table = _table(doc, p, create=True)
    if p.leaf not in table:
        where = ".".join(p.keys) or "the top level"
        raise BenchValueError(f"{p.text}: {where} has no field {p.leaf!r}")
    v = table[p.leaf]
    if p.index is not None:
        if not isinstance(v, (list, tuple)):
            raise BenchValueError(f"{p.text}: {p.leaf} is not a table, it has no [{p.index}]")
        if p.index >= len(v):
            raise BenchValueError(f"{p.text}: {p.leaf} has {len(v)} entries, no [{p.index}]")
        v = v[p.index]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BenchValueError(f"{p.text}: {v!r} is not a number")
    if p.reciprocal:
        if v == 0:
            raise BenchValueError(f"{p.text}: {p.leaf} is 0, it has no time constant")
        return 1.0 / float(v)
    return float(v)


def put(doc: dict[str, Any], p: Path, value: float) -> None:
    """Set ``p`` in ``doc`` to ``value`` (tables are copied to lists before a change)."""
    table = _table(doc, p, create=True)
    stored = 1.0 / value if p.reciprocal else float(value)
    if p.index is None:
        table[p.leaf] = stored
    else:
        arr = list(table[p.leaf])
        arr[p.index] = stored
        table[p.leaf] = arr
