"""A recording, read and put onto the bench's cycle grid: the excitation and the measurements.

MF4 (the bench's own ``plant.mf4`` or any MDF 4 file, read with asammdf) or CSV (a header row
of names, ``name [unit]`` where the unit is given).  Every channel is converted to the bench
signal's unit with pint and resampled onto the grid ``t_k = t_0 + k * cycle_s``: commands by
holding the last sample (what the plant received), measurements by linear interpolation.

The excitation, replayed as the plant's inputs:

* per element ``valve_command_ma.<E>`` (mA), or ``pressure_set_bar.<E>`` (bar; through the
  valve table), or else a ``gear`` channel (0 = neutral, -1 or 10 = R, else the gear's
  number): that gear's elements at ``hold_bar``, the others at 0;
* ``input_torque_set_nm`` and ``output_speed_set_rad_s``;
* ``pump_on``, ``drives_enabled``, ``park_request`` (0/1; 1, 1 and 0 when absent).
"""

from __future__ import annotations

import csv
import logging
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import ConfigError
from bench_server.core.signals import unit_of
from bench_server.plant.variants import signal_names

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import NDArray

    from bench_server.fit.spec import Recording
    from bench_server.plant.bench import BenchParams

F64 = np.float64
FLAGS = {"pump_on": 1.0, "drives_enabled": 1.0, "park_request": 0.0}
_HEADER = re.compile(r"^\s*(.*?)\s*(?:\[(.*)\])?\s*$")
_UNITS: Any = None


def _registry() -> Any:
    global _UNITS
    if _UNITS is None:
        import pint

        _UNITS = pint.UnitRegistry()
    return _UNITS


def bench_unit(signal: str) -> str:
    """Return the bench's unit of ``signal`` (by its name; flags and the gear: none)."""
    if signal.startswith("pressure_set_bar."):
        return "bar"
    return unit_of(signal)


def convert(values: NDArray[F64], unit: str, to: str) -> NDArray[F64]:
    """``values`` in ``unit`` expressed in ``to``.

    :raises ValueError: if either is not a unit or they do not convert.
    """
    if unit == to:
        return values
    import pint

    ureg = _registry()
    try:
        q = ureg.Quantity(values, unit.replace("·", "*") or "dimensionless")
        return np.asarray(q.to(to.replace("·", "*") or "dimensionless").magnitude, dtype=F64)
    except pint.errors.DimensionalityError:
        raise ValueError(f"{unit!r} does not convert to {to!r}") from None
    except (pint.errors.UndefinedUnitError, AssertionError, ValueError) as err:
        raise ValueError(f"not a unit: {err}") from None


class _File:
    """The channels of one file: ``get(name) -> (t, values, unit)``."""

    def __init__(self, path: Path, fmt: str, time_channel: str, where: str) -> None:
        self.path, self.where = path, where
        self._mdf: Any = None
        self._csv: dict[str, tuple[NDArray[F64], str]] = {}
        if not path.is_file():
            raise ConfigError(str(path), f"{where}.file", "no such file")
        if fmt == "mf4":
            from asammdf import MDF

            logging.getLogger("asammdf").setLevel(logging.ERROR)
            try:
                self._mdf = MDF(path)
            except Exception as err:
                raise ConfigError(str(path), f"{where}.file", f"not an MDF file: {err}") from None
            self.names = sorted(n for n in self._mdf.channels_db if not n.startswith("time"))
        else:
            self._read_csv(time_channel)

    def _read_csv(self, time_channel: str) -> None:
        path = self.path
        try:
            with path.open(newline="", encoding="utf-8") as f:
                rows = list(csv.reader(f))
            heads = [_HEADER.match(h).groups() for h in rows[0]]  # type: ignore[union-attr]
            data = np.array(rows[1:], dtype=F64).reshape(len(rows) - 1, len(heads))
        except (OSError, UnicodeDecodeError, ValueError, IndexError) as err:
            raise ConfigError(
                str(path), f"{self.where}.file", f"not a CSV of numbers: {err}"
            ) from None
        if data.shape[0] < 2:
            raise ConfigError(str(path), f"{self.where}.file", "needs two or more rows of values")
        for k, (name, unit) in enumerate(heads):
            self._csv[name] = (data[:, k], unit or "")
        if time_channel not in self._csv:
            raise ConfigError(
                str(path),
                f"{self.where}.time_channel",
                f"no column {time_channel!r} (columns: {', '.join(self._csv)})",
            )
        t, unit = self._csv.pop(time_channel)
        self._t = convert(t, unit or "s", "s")
        self.names = sorted(self._csv)

    def get(self, name: str) -> tuple[NDArray[F64], NDArray[F64], str | None] | None:
        if self._mdf is not None:
            if name not in self._mdf.channels_db:
                return None
            if len(self._mdf.channels_db[name]) > 1:
                raise ConfigError(str(self.path), f"{self.where}.channels",
                                  f"channel {name!r} is in more than one group")  # fmt: skip
            try:
                s = self._mdf.get(name)
            except Exception as err:
                raise ConfigError(str(self.path), f"{self.where}.channels",
                                  f"channel {name!r} cannot be read: {err}") from None  # fmt: skip
            return (
                np.asarray(s.timestamps, dtype=F64),
                np.asarray(s.samples, dtype=F64),
                s.unit or None,
            )
        if name not in self._csv:
            return None
        v, unit = self._csv[name]
        return self._t, v, unit or None

    def close(self) -> None:
        """Release the MDF file (a CSV is read whole at the start)."""
        if self._mdf is not None:
            self._mdf.close()
            self._mdf = None


@dataclass
class Data:
    """One recording on the cycle grid.

    :param cmd: valve commands ``(cycles, elements)`` (mA); the others ``(cycles,)``.
    :param measured: the residual signals ``(signals, cycles)`` in the bench's units.
    :param mask: the grid points inside the windows.
    :param scale: per residual signal, ``scale / weight``.
    """

    name: str
    t: NDArray[F64]
    cmd: NDArray[F64]
    pump: NDArray[np.bool_]
    enabled: NDArray[np.bool_]
    torque: NDArray[F64]
    speed: NDArray[F64]
    park: NDArray[np.bool_]
    signals: tuple[str, ...]
    measured: NDArray[F64]
    mask: NDArray[np.bool_]
    scale: NDArray[F64]
    start: tuple[str | None, float, float]


def read(rec: Recording, where: str, path: Path, params: BenchParams, start: Any) -> Data:
    """Read ``rec`` (the spec's ``where``, its file at ``path``) onto the grid of ``params``.

    :param start: the configuration's ``[start]`` (the default start state and hold pressure).
    :raises ConfigError: naming the file, the field and the reason.
    """
    fmt = rec.format or ("csv" if path.suffix.lower() == ".csv" else "mf4")
    els = params.train.element_names
    known = set(signal_names(els)) | set(excitation(els))
    for i, m in enumerate(rec.channels):
        if m.signal not in known:
            raise ConfigError(str(path), f"{where}.channels[{i}].signal",
                              f"{m.signal!r} is no bench signal of a recording")  # fmt: skip
    f = _File(path, fmt, rec.time_channel, where)
    try:
        return _read(rec, where, path, params, start, f)
    finally:
        f.close()


def excitation(elements: tuple[str, ...]) -> tuple[str, ...]:
    """Return the input signals a recording may hold (see the module)."""
    return ("input_torque_set_nm", "output_speed_set_rad_s", *FLAGS, "gear",
            *(f"valve_command_ma.{e}" for e in elements),
            *(f"pressure_set_bar.{e}" for e in elements))  # fmt: skip


def _read(
    rec: Recording, where: str, path: Path, params: BenchParams, start: Any, f: _File
) -> Data:
    mapped = {m.signal: (i, m) for i, m in enumerate(rec.channels)}
    els = params.train.element_names

    def channel(signal: str, required: bool) -> tuple[NDArray[F64], NDArray[F64]] | None:
        i, m = mapped.get(signal, (None, None))
        name = m.channel if m is not None else signal
        got = f.get(name)
        field = f"{where}.channels[{i}].channel" if i is not None else f"{where}.channels"
        if got is None:
            if not required and m is None:
                return None
            shown = ", ".join(f.names[:12]) + (", ..." if len(f.names) > 12 else "")
            raise ConfigError(
                str(path), field, f"no channel {name!r} for {signal} (the file has: {shown})"
            )
        t, v, unit = got
        unit = m.unit if m is not None and m.unit is not None else unit
        unit = bench_unit(signal) if unit is None else unit
        try:
            v = convert(v, unit, bench_unit(signal))
        except ValueError as err:
            ufield = f"{where}.channels[{i}].unit" if i is not None else f"{where}.channels"
            raise ConfigError(str(path), ufield, f"{name}: {err}") from None
        if m is not None:
            v = v * m.scale
        if t.size < 2 or np.any(np.diff(t) <= 0):
            raise ConfigError(str(path), field, f"{name}: needs 2 or more samples, time rising")
        return t, v

    wanted = [r.signal for r in rec.residuals]
    inputs = ["input_torque_set_nm", "output_speed_set_rad_s"]
    got: dict[str, tuple[NDArray[F64], NDArray[F64]]] = {}
    for sig in [*wanted, *inputs]:
        c = channel(sig, required=True)
        assert c is not None
        got[sig] = c
    for sig in [
        *FLAGS,
        *(f"valve_command_ma.{e}" for e in els),
        *(f"pressure_set_bar.{e}" for e in els),
        "gear",
    ]:
        c = channel(sig, required=False)
        if c is not None:
            got[sig] = c
    t0 = max(t[0] for t, _ in got.values())
    t1 = min(t[-1] for t, _ in got.values())
    h = params.cycle_s
    n = int(np.floor((t1 - t0) / h + 1e-6)) + 1
    if n < 2:
        raise ConfigError(str(path), f"{where}.file", "the channels share less than two cycles")
    grid = t0 + h * np.arange(n)

    def held(sig: str) -> NDArray[F64]:
        t, v = got[sig]
        i = np.searchsorted(t, grid + 1e-6 * h, side="right") - 1
        out: NDArray[F64] = v[np.clip(i, 0, t.size - 1)]
        return out

    st_gear = rec.start.gear if rec.start.gear is not None else start.gear
    hold = rec.hold_bar if rec.hold_bar is not None else start.hold_pressure_bar
    valve = params.elements[0].actuator.valve
    cmd = np.empty((n, len(els)))
    gear_ch = held("gear") if "gear" in got else None
    for k, e in enumerate(els):
        if f"valve_command_ma.{e}" in got:
            cmd[:, k] = held(f"valve_command_ma.{e}")
        elif f"pressure_set_bar.{e}" in got:
            cmd[:, k] = np.interp(held(f"pressure_set_bar.{e}"), valve.y, valve.x)
        elif gear_ch is not None:
            on = np.array([e in _gear_elements(params, code) for code in gear_ch])
            cmd[:, k] = np.where(on, np.interp(hold, valve.y, valve.x), 0.0)
        else:
            raise ConfigError(
                str(path),
                f"{where}.channels",
                f"no command for element {e}: valve_command_ma.{e}, pressure_set_bar.{e} or gear",
            )
    flags = {s: held(s) != 0.0 if s in got else np.full(n, v != 0.0) for s, v in FLAGS.items()}

    def sampled(sig: str) -> NDArray[F64]:
        t, v = got[sig]
        if t.size == n and np.all(np.abs(t - grid) <= 1e-6 * h):  # on the grid already
            return v
        out: NDArray[F64] = np.interp(grid, t, v)
        return out

    measured = np.array([sampled(s) for s in wanted])
    mask = np.zeros(n, dtype=np.bool_)
    for i, (a, b) in enumerate(rec.windows or ((t0, t1),)):
        if a < t0 - 1e-9 or b > t1 + 1e-9:
            raise ConfigError(
                str(path),
                f"{where}.windows[{i}]",
                f"[{a:g}, {b:g}] s is not inside the recording ({t0:g} to {t1:g} s)",
            )
        inside = (grid >= a - 1e-9) & (grid <= b + 1e-9)
        if inside.sum() < 2:
            raise ConfigError(str(path), f"{where}.windows[{i}]", "holds less than 2 cycles")
        mask |= inside
    scale = np.empty(len(wanted))
    for i, r in enumerate(rec.residuals):
        s = r.scale
        if s is None:
            m = measured[i][mask]
            s = float(m.max() - m.min())
            if s <= 0.0:
                raise ConfigError(
                    str(path),
                    f"{where}.residuals[{i}].scale",
                    f"{r.signal} is constant in the windows: give a scale",
                )
        scale[i] = s / r.weight
    w_out = rec.start.output_speed_rad_s
    p0 = rec.start.pressure_bar
    return Data(
        name=rec.name or (path.parent.name if path.stem == "plant" else path.stem),
        t=grid,
        cmd=cmd,
        pump=flags["pump_on"],
        enabled=flags["drives_enabled"],
        torque=held("input_torque_set_nm"),
        speed=held("output_speed_set_rad_s"),
        park=flags["park_request"],
        signals=tuple(wanted),
        measured=measured,
        mask=mask,
        scale=scale,
        start=(
            st_gear,
            start.output_speed_rad_s if w_out is None else w_out,
            hold if p0 is None else p0,
        ),
    )


def _gear_elements(params: BenchParams, code: float) -> tuple[str, ...]:
    c = round(code)
    if c == 0:
        return ()
    name = "R" if c in (-1, 10) else str(c)
    g = params.train.gears.get(name)
    return g.elements if g is not None else ()
