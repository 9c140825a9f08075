"""What the TCU and the PLC read as speeds: exact plant speeds, dropouts, or sensor readings.

With ``[sensors]`` off the TCU reads the plant's shaft speeds (a dropped-out sensor reads 0)
and the PLC the plant's dyno speeds.  With it on, both read
:class:`~bench_server.plant.sensors.Sensing`: the TCU its three pulse-wheel sensors, the PLC
the two dyno encoders.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench_server.plant.ports import replaced

if TYPE_CHECKING:
    from bench_server.plant.gearset import GearTrain
    from bench_server.plant.ports import PlantOutputs


def with_speeds(
    out: PlantOutputs, train: GearTrain, w_int: int, w_in: float, w_out: float, w_i: float
) -> PlantOutputs:
    """``out`` with the input, output and intermediate speeds replaced (shafts and scalars)."""
    speeds = list(out.shaft_speeds_rad_s)
    speeds[train.i_in], speeds[train.i_out], speeds[w_int] = w_in, w_out, w_i
    return replaced(out, shaft_speeds_rad_s=tuple(speeds), w_in_rad_s=w_in, w_out_rad_s=w_out)


def dropout_view(
    out: PlantOutputs, train: GearTrain, w_int: int, dropout: frozenset[str]
) -> PlantOutputs:
    """``out`` as the TCU sees it with the sensors in ``dropout`` reading 0."""
    d = dropout
    speeds = list(out.shaft_speeds_rad_s)
    if "input" in d:
        speeds[train.i_in] = 0.0
    if "output" in d:
        speeds[train.i_out] = 0.0
    if "intermediate" in d:
        speeds[w_int] = 0.0
    return replaced(
        out,
        shaft_speeds_rad_s=tuple(speeds),
        w_in_rad_s=0.0 if "input" in d else out.w_in_rad_s,
        w_out_rad_s=0.0 if "output" in d else out.w_out_rad_s,
    )


def encoder_view(out: PlantOutputs, w_in: float, w_out: float) -> PlantOutputs:
    """``out`` as the PLC sees it: the dyno speeds are the encoders' readings."""
    return replaced(out, w_in_rad_s=w_in, w_out_rad_s=w_out)
