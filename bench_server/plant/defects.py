"""Unit-under-test defects: what a faulty transmission does differently, as parameters.

Each defect is a change of the physical parameters of one shift element, or of one speed
sensor, so that the plant stays the validated model and a defect is as reproducible as the
good unit.  The EOL procedures must catch them:

=======================  =========  =========================================================
kind                     default    what changes
=======================  =========  =========================================================
wrong_return_spring      1.2        the return-spring plateaus p_rs^a, p_rs^d and their rises
                                    scale by ``factor`` (a spring 20 % too stiff)
weak_clutch              0.7        mu_static and the mu_slip table scale by ``factor``
slow_fill                2.0        t_gap scales by ``factor`` (a slow fill of the gap)
leaking_actuator         0.75       the valve's target pressures scale by ``factor``: the
                                    actuator never reaches the commanded p_set
speed_sensor_dropout     --         the named sensor (``input``, ``output``, ``intermediate``)
                                    reads 0 for the TCU; with ``[sensors]`` on it gives no
                                    edges (the TCU reads 0 after two sample periods)
sensor_missing_tooth     1          (``[sensors]`` on) the named sensor's wheel lacks
                                    ``factor`` consecutive teeth once per revolution
sensor_wrong_teeth       1.1        (``[sensors]`` on) the wheel has ``factor`` times the
                                    teeth the TCU computes with (z_real = round(factor z_cfg)):
                                    the TCU reads ``z_real / z_cfg`` times the speed
dragging_clutch          0.25       the element's clearance scales by ``factor``: its drag
                                    rises by ``1/factor`` (needs ``[drag]``)
weak_park_spring         0.3        ``element = "park"``: the pawl spring's force scales by
                                    ``factor``, its drop time by ``1/sqrt(factor)`` (needs
                                    ``[park_lock]``): the ratchet speed falls
worn_pump                0.5        ``element = "pump"``: the mechanical pump's volumetric
                                    efficiency scales by ``factor`` (needs ``[supply]``)
=======================  =========  =========================================================

Sensor defects leave the plant unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchValueError
from bench_server.plant.lookup import LookupTable

if TYPE_CHECKING:
    from collections.abc import Sequence

    from bench_server.plant.bench import BenchParams
    from bench_server.plant.shift_element import ShiftElementParams

#: defect kind -> default factor (None: not a factor)
KINDS: dict[str, float | None] = {
    "wrong_return_spring": 1.2,
    "weak_clutch": 0.7,
    "slow_fill": 2.0,
    "leaking_actuator": 0.75,
    "speed_sensor_dropout": None,
    "sensor_missing_tooth": 1.0,
    "sensor_wrong_teeth": 1.1,
    "dragging_clutch": 0.25,
    "worn_pump": 0.5,
    "weak_park_spring": 0.3,
}
SENSORS = ("input", "output", "intermediate")
#: the defects of a speed sensor (the plant is unchanged; ``element`` names the sensor)
SENSOR_KINDS = ("speed_sensor_dropout", "sensor_missing_tooth", "sensor_wrong_teeth")
#: the sensor defects that need ``[sensors] enabled = true`` (pulse wheels to act on)
WHEEL_KINDS = ("sensor_missing_tooth", "sensor_wrong_teeth")


@dataclass(frozen=True, slots=True)
class Defect:
    """One defect of the unit under test.

    :param kind: one of :data:`KINDS`.
    :param element: the shift element (element defects) or the sensor (sensor dropout).
    :param factor: the scale factor of an element defect; None: the kind's default.
    """

    kind: str
    element: str
    factor: float | None = None

    def checked(self, element_names: Sequence[str]) -> Defect:
        """Return the defect with its factor filled in.

        :raises BenchValueError: naming what is wrong (kind, element or factor).
        """
        if self.kind not in KINDS:
            raise BenchValueError(f"unknown defect {self.kind!r}; defects: {', '.join(KINDS)}")
        if self.kind in SENSOR_KINDS:
            return self._sensor_checked()
        if self.kind in ("worn_pump", "weak_park_spring"):
            want = "pump" if self.kind == "worn_pump" else "park"
            if self.element != want:
                raise BenchValueError(f'{self.kind} needs element = "{want}", got {self.element!r}')
        elif self.element not in element_names:
            raise BenchValueError(
                f"{self.kind} needs a shift element ({', '.join(element_names)}), "
                f"got {self.element!r}"
            )
        factor = KINDS[self.kind] if self.factor is None else self.factor
        assert factor is not None
        if not 0.0 < factor <= 10.0:
            raise BenchValueError(f"{self.kind} factor must be in (0, 10], got {factor:g}")
        return replace(self, factor=factor)

    def _sensor_checked(self) -> Defect:
        if self.element not in SENSORS:
            raise BenchValueError(
                f"{self.kind} needs a sensor ({', '.join(SENSORS)}), got {self.element!r}"
            )
        if self.kind == "speed_sensor_dropout":
            if self.factor is not None:
                raise BenchValueError("speed_sensor_dropout takes no factor")
            return self
        f = KINDS[self.kind] if self.factor is None else self.factor
        assert f is not None
        if self.kind == "sensor_missing_tooth" and not (f >= 1.0 and f == round(f)):
            raise BenchValueError(f"sensor_missing_tooth factor is a tooth count >= 1, got {f:g}")
        if not 0.0 < f <= 10.0:
            raise BenchValueError(f"{self.kind} factor must be in (0, 10], got {f:g}")
        return replace(self, factor=f)


def _element(d: Defect, names: Sequence[str]) -> int:
    return list(names).index(d.element)


def _scaled(table: LookupTable, factor: float) -> LookupTable:
    """``table`` with every value times ``factor`` (the breakpoints stay)."""
    return LookupTable(table.x, tuple(v * factor for v in table.y))


def _with(e: ShiftElementParams, d: Defect) -> ShiftElementParams:
    f = d.factor
    assert f is not None
    a = e.actuator
    if d.kind == "wrong_return_spring":
        a = replace(
            a,
            p_rs_apply_bar=a.p_rs_apply_bar * f,
            dp_rs_apply_bar=a.dp_rs_apply_bar * f,
            p_rs_release_bar=a.p_rs_release_bar * f,
            dp_rs_release_bar=a.dp_rs_release_bar * f,
        )
        return replace(e, actuator=a)
    if d.kind == "weak_clutch":
        return replace(e, mu_static=e.mu_static * f, mu_slip=_scaled(e.mu_slip, f))
    if d.kind == "slow_fill":
        return replace(e, actuator=replace(a, t_gap_s=a.t_gap_s * f))
    if d.kind == "leaking_actuator":
        return replace(e, actuator=replace(a, valve=_scaled(a.valve, f)))
    raise AssertionError(d.kind)  # pragma: no cover - checked() refuses other kinds


def apply(params: BenchParams, defects: Sequence[Defect]) -> BenchParams:
    """Return the bench parameters of a unit with ``defects`` (sensor defects are not).

    :raises BenchValueError: for an unknown kind, element or sensor, or a bad factor.
    """
    names = params.train.element_names
    elements = list(params.elements)
    ef, park = params.effects, params.park
    for d in defects:
        d = d.checked(names)
        if d.kind in SENSOR_KINDS:
            continue
        assert d.factor is not None
        if d.kind == "dragging_clutch":
            gaps = {**ef.drag.clearance_factor, d.element: d.factor}
            ef = replace(ef, drag=replace(ef.drag, clearance_factor=gaps))
        elif d.kind == "worn_pump":
            ef = replace(ef, supply=replace(ef.supply, pump_factor=d.factor))
        elif d.kind == "weak_park_spring":
            pk = params.park
            spring = pk.spring_force_n * d.factor
            park = replace(pk, spring_force_n=spring, drop_time_s=pk.drop_time_s / d.factor**0.5)
        else:
            k = _element(d, names)
            elements[k] = _with(elements[k], d)
    return replace(params, elements=tuple(elements), effects=ef, park=park)
