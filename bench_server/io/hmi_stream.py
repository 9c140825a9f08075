"""What the web HMI shows, taken from the cycle's outputs without I/O (sans-I/O, unit-tested).

* :func:`sample_message`: one chart sample of a cycle (speeds, torques, gear, pressures,
  actuator states, oil), sent ``rate_hz`` times a second;
* :class:`TimingBatch`: the cycles' timing records, batched;
* :class:`ShiftCapture`: every cycle's pressures, speeds and output torque around the last
  shift, frozen when the shift has ended (the shift view, like the paper's Figs. 14/15);
* :func:`rates`: requests per second of each endpoint, from two ``status`` replies.

A *shift* is a change of the set of engaged shift elements (actuators out of S1). The capture
starts :data:`PRE_S` before that change and ends when the set has not changed for
:data:`QUIET_S` (or after :data:`LONGEST_S`); the off-going element is the one that left the
set, the on-coming one the one that joined it.
"""

from __future__ import annotations

import json
from collections import deque
from typing import Any

#: the plant's outputs of one cycle (``bench_server.plant.ports.PlantOutputs``, which io
#: does not name)
PlantOutputs = Any

#: captured before the change of engaged elements (s)
PRE_S = 0.2
#: the set must stay unchanged this long for the shift to have ended (s)
QUIET_S = 0.6
#: the longest capture (s)
LONGEST_S = 3.0
#: the on-coming element is synchronised when its slip stays below this (rad/s)
SYNC_SLIP_RAD_S = 1.0


def dumps(msg: dict[str, Any]) -> str:
    """Encode one message as compact JSON (NaN and infinity as null)."""
    try:
        return json.dumps(msg, separators=(",", ":"), allow_nan=False)
    except ValueError:  # a NaN somewhere: rare, so the slow path
        return json.dumps(_finite(msg), separators=(",", ":"))


def _finite(v: Any) -> Any:
    if isinstance(v, float):
        return v if v == v and abs(v) != float("inf") else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    return v


def sample_message(out: PlantOutputs, k: int, paused: bool, gear: str | None) -> dict[str, Any]:
    """Return the chart sample of cycle ``k`` (per-element lists in the elements' order).

    Values are rounded to 0.001 of their unit, below what the pages show (0.01).
    """
    return {
        "type": "sample",
        "k": k,
        "t": round(out.t_s, 4),
        "paused": paused,
        "w_in": round(out.w_in_rad_s, 3),
        "w_out": round(out.w_out_rad_s, 3),
        "t_in": round(out.t_in_nm, 3),
        "t_out": round(out.t_out_nm, 3),
        "gear": gear,
        "p": [round(p, 3) for p in out.pressures_bar],
        "a": list(out.actuator_states),
        "oil": round(out.oil_temperature_c, 3),
        "line": round(out.line_pressure_bar, 3),
        "park": out.park_state,
    }


class TimingBatch:
    """The timing records of the cycles since the last batch (wake latency, execution time)."""

    def __init__(self) -> None:
        """Empty."""
        self.k0: int | None = None
        self.lat: list[float] = []
        self.exe: list[float] = []
        self.overrun: list[int] = []
        self.skipped: list[int] = []

    def add(self, rec: Any) -> None:
        """Take one cycle's record (a :class:`~bench_server.runtime.cycle` timing record)."""
        if self.k0 is None:
            self.k0 = rec.index
        self.lat.append(round(rec.latency_ns / 1e3, 1))
        self.exe.append(round(rec.exec_ns / 1e3, 1))
        self.overrun.append(int(rec.overrun))
        self.skipped.append(rec.skipped)

    def __len__(self) -> int:
        return len(self.lat)

    def take(self) -> dict[str, Any]:
        """Return the batch as a ``timing`` message and start a new one."""
        msg = {
            "type": "timing", "k0": self.k0, "lat_us": self.lat, "exec_us": self.exe,
            "overrun": self.overrun, "skipped": self.skipped,
        }  # fmt: skip
        self.__init__()  # type: ignore[misc]
        return msg


class ShiftCapture:
    """The last shift's traces at every cycle (see the module).

    :param elements: the shift elements' names, in the plant's order.
    :param cycle_s: the cycle (one row per cycle).
    :param gears: the gear of each set of engaged elements (the shift matrix); a set that is
        none (a shift under way at the start) is named by the TCU's gear instead.
    """

    def __init__(
        self,
        elements: tuple[str, ...],
        cycle_s: float,
        gears: dict[frozenset[str], str] | None = None,
    ) -> None:
        """Nothing captured; the next cycle's engaged set is the reference."""
        self.elements = elements
        self.gears = gears or {}
        self.cycle_s = cycle_s
        self._pre: deque[tuple[Any, ...]] = deque(maxlen=max(1, round(PRE_S / cycle_s)))
        self._rows: list[tuple[Any, ...]] | None = None  # capturing: the rows so far
        self._states: tuple[str, ...] | None = None
        self._engaged: frozenset[int] | None = None
        self._from: tuple[frozenset[int], str | None, float] = (frozenset(), None, 0.0)
        self._changed_t = 0.0
        self._gear: str | None = None
        self.last: dict[str, Any] | None = None  # the last completed shift
        self.shifts = 0

    def update(self, out: PlantOutputs, gear: str | None) -> dict[str, Any] | None:
        """Take one cycle's outputs; return the shift that has just ended, if one has."""
        row = (out.t_s, out.w_in_rad_s, out.w_out_rad_s, out.t_out_nm, out.pressures_bar,
               out.slip_rad_s)  # fmt: skip
        t = out.t_s
        if (self._pre and t < self._pre[-1][0]) or (self._rows and t < self._rows[-1][0]):
            self._pre.clear()  # time went back (a reset): no shift, a new reference
            self._rows, self._states, self._engaged = None, None, None
        if out.actuator_states != self._states:
            self._states = out.actuator_states
            engaged = frozenset(i for i, s in enumerate(out.actuator_states) if s != "S1")
            if self._engaged is not None and engaged != self._engaged:
                if self._rows is None:  # a shift starts
                    self._rows = list(self._pre)
                    self._from = (self._engaged, self._gear, t)
                self._changed_t = t
            self._engaged = engaged
        self._gear = gear
        if self._rows is None:
            self._pre.append(row)
            return None
        self._rows.append(row)
        if t - self._changed_t < QUIET_S and t - self._from[2] < LONGEST_S:
            return None
        shift = self._finish(gear)
        self._pre.clear()
        return shift

    def _finish(self, gear: str | None) -> dict[str, Any]:
        rows, self._rows = self._rows or [], None
        before, from_gear, t0 = self._from
        after = self._engaged or frozenset()
        names = self.elements
        from_gear = self._gear_of(before, from_gear)
        gear = self._gear_of(after, gear)
        off = next((names[i] for i in sorted(before - after)), None)
        on = next((names[i] for i in sorted(after - before)), None)
        t_ms = [round((r[0] - t0) * 1e3, 3) for r in rows]
        sync_ms = None
        if on is not None:
            j = names.index(on)
            for i in range(len(rows) - 1, -1, -1):  # the last time it was still slipping
                if abs(rows[i][5][j]) >= SYNC_SLIP_RAD_S:
                    sync_ms = t_ms[i + 1] if i + 1 < len(rows) and t_ms[i + 1] >= 0 else None
                    break
        self.shifts += 1
        self.last = {
            "from": from_gear, "to": gear, "t0_s": round(t0, 4), "dt_ms": self.cycle_s * 1e3,
            "t_ms": t_ms, "off": off, "on": on, "sync_ms": sync_ms,
            "p": {n: [round(r[4][i], 4) for r in rows] for i, n in enumerate(names)},
            "w_in": [round(r[1], 3) for r in rows], "w_out": [round(r[2], 3) for r in rows],
            "t_out": [round(r[3], 2) for r in rows],
        }  # fmt: skip
        return self.last

    def _gear_of(self, engaged: frozenset[int], tcu_gear: str | None) -> str | None:
        return self.gears.get(frozenset(self.elements[i] for i in engaged), tcu_gear)


#: request counters of the ``status`` reply: rate name -> paths of counters added up
COUNTERS: dict[str, tuple[tuple[str, ...], ...]] = {
    "modbus": (("plc", "fieldbus", "ModbusEndpoint", "reads"),
               ("plc", "fieldbus", "ModbusEndpoint", "writes")),
    "opcua": (("plc", "fieldbus", "OpcUaEndpoint", "writes"),),
    "s7": (("plc", "fieldbus", "S7Endpoint", "reads"), ("plc", "fieldbus", "S7Endpoint", "writes")),
    "can_rx": (("can", "rx"),),
    "can_tx": (("can", "tx"),),
    "socketcand": (("can", "socketcand", "from_clients"),),
    "telemetry": (("telemetry_sent",),),
}  # fmt: skip


def counters(status: dict[str, Any]) -> dict[str, float]:
    """Return the request counters of a ``status`` reply (those of endpoints that are on)."""
    out: dict[str, float] = {}
    for name, paths in COUNTERS.items():
        total, found = 0.0, False
        for path in paths:
            v: Any = status
            for key in path:
                v = v.get(key) if isinstance(v, dict) else None
            if isinstance(v, int | float) and not isinstance(v, bool):
                total += v
                found = True
        if found:
            out[name] = total
    return out


def rates(before: dict[str, float], after: dict[str, float], dt_s: float) -> dict[str, float]:
    """Return counts per second between two :func:`counters` ``dt_s`` apart."""
    if dt_s <= 0.0:
        return {}
    return {k: round((v - before[k]) / dt_s, 1) for k, v in after.items() if k in before}
