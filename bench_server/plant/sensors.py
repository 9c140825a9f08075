"""Speed measurement: the transmission's pulse-wheel sensors and the dynamometers' encoders.

The equations are those of :func:`bench_server.plant.models.sensor.speed_sensor` (one
compiled function); this module holds the parameters, the state of each sensor of a bench,
and what the TCU and the PLC read from them.

* TCU sensors ``input``, ``output``, ``intermediate``: the transmission's own sensors, one
  per shaft, read by the TCU (CAN ``w_in_rpm``, ``w_out_rpm``, ``w_int_rpm``, diagnosis).
* Encoders ``input``, ``output``: the bench's dynamometer speed measurement, read by the PLC
  (fieldbus ``w_in_rad_s``, ``w_out_rad_s``, interlocks, at-speed check).

Sensor defects of the unit under test (see :mod:`bench_server.plant.defects`) change the
TCU sensors' parameters only; the encoders belong to the bench.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from bench_server.plant.models.sensor import (
    P_DIR,
    P_DROPOUT,
    P_MISSING,
    P_NAVG,
    P_T_US,
    P_Z_CFG,
    P_Z_REAL,
    S_OUT,
    SENSOR_PARAMS,
    initial_state,
    speed_sensor_bank,
    speed_sensor_trace,
    state_size,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from bench_server.plant.defects import Defect

TCU_SENSORS = ("input", "output", "intermediate")
ENCODERS = ("input", "output")


@dataclass(frozen=True, slots=True)
class SensorParams:
    """One pulse-wheel sensor (or encoder) and the counter that reads it.

    :param teeth: teeth (encoder: lines) the counter computes with, ``z_cfg``.
    :param sample_period_s: sample period ``T`` of the speed computation.
    :param average_samples: the output is the mean of this many samples.
    :param direction: the sensor reports the direction (else the magnitude only).
    :param real_teeth: teeth on the wheel, ``z_real`` (0: the same as ``teeth``).
    :param missing_teeth: consecutive teeth missing once per revolution.
    :param dropout: the sensor gives no edges.
    """

    teeth: int
    sample_period_s: float
    average_samples: int = 1
    direction: bool = True
    real_teeth: int = 0
    missing_teeth: int = 0
    dropout: bool = False

    def array(self) -> NDArray[np.float64]:
        """Return the parameter array of :func:`~bench_server.plant.models.sensor.speed_sensor`."""
        p = np.zeros(SENSOR_PARAMS)
        p[P_Z_REAL] = self.real_teeth or self.teeth
        p[P_Z_CFG] = self.teeth
        p[P_T_US] = round(self.sample_period_s * 1e6)
        p[P_NAVG] = self.average_samples
        p[P_DIR] = float(self.direction)
        p[P_MISSING] = self.missing_teeth
        p[P_DROPOUT] = float(self.dropout)
        return p

    def min_speed_rad_s(self) -> float:
        """Slowest speed read as non-zero: one edge per two sample periods."""
        return math.pi / (2.0 * self.teeth * self.sample_period_s)

    def quantum(self, w_rad_s: float) -> float:
        """Relative resolution at ``w_rad_s``: 1 us over the time the counted edges span.

        The edges of one sample span the whole edge intervals ending in the window, at least
        one interval and about one sample period.
        """
        w = abs(w_rad_s)
        if w < self.min_speed_rad_s():
            return math.inf
        edge_s = math.pi / (self.teeth * w)
        span = max(edge_s, edge_s * math.floor(self.sample_period_s / edge_s))
        return 1e-6 / span


@dataclass(frozen=True, slots=True)
class SensingParams:
    """Every speed sensor of a bench: the TCU's three and the two dyno encoders."""

    tcu: tuple[SensorParams, SensorParams, SensorParams]
    encoder: SensorParams

    def with_defects(self, defects: Sequence[Defect]) -> SensingParams:
        """Return the TCU sensors of a unit with ``defects`` (checked; element defects ignored)."""
        tcu = list(self.tcu)
        for d in defects:
            if d.element not in TCU_SENSORS or not d.kind.startswith(("sensor_", "speed_sensor")):
                continue
            k = TCU_SENSORS.index(d.element)
            z = tcu[k].teeth
            if d.kind == "speed_sensor_dropout":
                tcu[k] = replace(tcu[k], dropout=True)
            elif d.kind == "sensor_missing_tooth":
                tcu[k] = replace(tcu[k], missing_teeth=round(d.factor or 1.0))
            elif d.kind == "sensor_wrong_teeth":
                tcu[k] = replace(tcu[k], real_teeth=max(1, round((d.factor or 1.0) * z)))
        return replace(self, tcu=(tcu[0], tcu[1], tcu[2]))


def measure(sp: SensorParams, w: NDArray[np.float64], cycle_s: float) -> NDArray[np.float64]:
    """Return the sensor's output after each cycle of the trace ``w`` (steady at w[0] before)."""
    p = sp.array()
    s = initial_state(p, float(w[0]), 0.0)
    w = np.ascontiguousarray(w, float)
    out: NDArray[np.float64] = speed_sensor_trace(p, s, w, 0.0, cycle_s)
    return out


class Sensing:
    """The speed sensors of one bench, stepped once per plant cycle (one compiled call)."""

    def __init__(self, params: SensingParams, cycle_s: float) -> None:
        """Take the sensors' parameters; the states start at the first :meth:`update`."""
        self.good = params
        self.cycle_s = cycle_s
        self._started = False
        self._w0 = np.zeros(5)
        self._w1 = np.zeros(5)
        self._out = np.zeros(5)
        self.values: tuple[float, ...] = (0.0,) * 5
        self.set_defects(())
        self._s = np.zeros((5, max(state_size(p) for p in self._p)))
        self._compile()

    def _compile(self) -> None:
        """Step the compiled bank once on scratch states: numba compiles (or loads) it now.

        Otherwise the first timed cycle compiles it: about a second on a fresh install, long
        enough to overrun and to let the control socket's replies time out.
        """
        s = np.zeros_like(self._s)
        for i, p in enumerate(self._p):
            row = initial_state(p, 0.0, 0.0)
            s[i, : row.shape[0]] = row
        w = np.zeros(5)
        speed_sensor_bank(self._p, s, w, w, 0.0, self.cycle_s, np.zeros(5))

    def set_defects(self, defects: Sequence[Defect]) -> None:
        """Give the TCU sensors the unit's sensor defects (the states carry on)."""
        sp = self.good.with_defects(defects)
        self._p = np.stack([s.array() for s in (*sp.tcu, sp.encoder, sp.encoder)])

    def restart(self) -> None:
        """Forget the states (the plant jumped): the next update starts them steady."""
        self._started = False

    def update(self, speeds: tuple[float, ...], t_s: float) -> tuple[float, ...]:
        """One cycle ending at ``t_s`` at the speeds ``(w_in, w_out, w_int, w_in, w_out)``.

        :return: the readings ``(tcu_in, tcu_out, tcu_int, encoder_in, encoder_out)`` (rad/s).
        """
        w1 = self._w1
        w1[:] = speeds
        if not self._started:
            self._started = True
            for i, p in enumerate(self._p):
                row = initial_state(p, speeds[i], t_s)
                self._s[i, : row.shape[0]] = row
            self._out[:] = self._s[:, S_OUT]
        else:
            h = self.cycle_s
            speed_sensor_bank(self._p, self._s, self._w0, w1, t_s - h, h, self._out)
        self._w0, self._w1 = w1, self._w0
        self.values = tuple(self._out.tolist())
        return self.values
