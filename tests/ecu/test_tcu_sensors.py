"""Over the station: with ``[sensors]`` on the TCU reads its pulse wheels, the PLC the encoders.

The bench starts in 3rd at 100 rad/s output (input 231.5, intermediate W3 333.3 rad/s).  The
TCU's CAN status values (``w_in_rpm``, ...) then equal the sensors' readings, not the plant's
speeds; the fieldbus dyno speeds are the encoders'.  With ``[sensors]`` off nothing changes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from bench_server.config import load_config
from bench_server.config.station import station_parts
from bench_server.core.errors import ConfigError
from bench_server.core.signals import InvalidValueError
from bench_server.plant.kernel import FastBench
from bench_server.plant.models.sensor import initial_state, speed_sensor
from bench_server.station import Station
from bench_server.station.requests import InjectFault, Reset

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

RPM = 60.0 / (2.0 * math.pi)
ON = {"sensors.enabled": (True, "test")}
OFF = {"sensors.enabled": (False, "test")}


def station(cfg: BenchConfig, params: BenchParams) -> Station:
    return Station(station_parts(cfg, params, FastBench(params), image=True))


def run(st: Station, n: int) -> list[tuple[float, ...]]:
    """Step ``n`` cycles; return (w_in, w_out, w_int) of the plant after each."""
    out = []
    for k in range(n):
        st.cycle(k)
        assert st.last is not None
        out.append((st.last.w_in_rad_s, st.last.w_out_rad_s, st.last.shaft_speeds_rad_s[st._w_int]))
    return out


def test_tcu_speeds_are_the_sensors_readings_of_the_plant_speeds(bench_params: BenchParams) -> None:
    cfg = load_config(overrides=ON)
    st = station(cfg, bench_params)
    speeds = np.array(run(st, 1000))
    status = st.tcu.status(st._w_int, 1)
    # the same sensor run by hand over the plant's speeds: steady at the end of cycle 0, and
    # the TCU's status holds what it was given at the start of the last cycle (999)
    sp = st.sensing.good.tcu[0]  # type: ignore[union-attr]
    p = sp.array()
    for col, name in enumerate(("w_in_rpm", "w_out_rpm", "w_int_rpm")):
        s = initial_state(p, speeds[0, col], 1e-3)
        for k in range(1, 999):
            v = speed_sensor(p, s, speeds[k - 1, col], speeds[k, col], k * 1e-3, 1e-3)
        assert status[name] == pytest.approx(v * RPM, rel=1e-12)
        assert status[name] != speeds[-1, col] * RPM  # quantised, not the plant's value
        assert status[name] == pytest.approx(speeds[-1, col] * RPM, rel=1e-4)
    assert status["gear"] == 3.0  # the gear estimate still holds
    # the PLC serves the encoders' speeds: within their 1e-3 quantum, not exact
    enc = st.image.value("w_out_rad_s")  # type: ignore[union-attr]
    assert enc == pytest.approx(speeds[-1, 1], rel=2e-3)
    assert enc == pytest.approx(st.sensing.values[4], rel=1e-7)  # type: ignore[union-attr]  # float32 tag
    assert enc != pytest.approx(speeds[-1, 1], rel=1e-5)


def test_with_sensors_off_everything_reads_the_plant(bench_params: BenchParams) -> None:
    st = station(load_config(overrides=OFF), bench_params)
    assert st.sensing is None
    speeds = run(st, 50)
    status = st.tcu.status(st._w_int, 1)  # what the TCU was given in the last cycle's start
    assert (status["w_in_rpm"], status["w_out_rpm"], status["w_int_rpm"]) == tuple(
        v * RPM for v in speeds[-2]
    )
    assert st.image.value("w_out_rad_s") == pytest.approx(speeds[-1][1], rel=1e-7)  # type: ignore[union-attr]


def test_a_dropout_with_sensors_on_reads_zero_after_two_periods_and_the_mean(
    bench_params: BenchParams,
) -> None:
    st = station(load_config(overrides=ON), bench_params)
    run(st, 100)
    st.apply(InjectFault(fault="speed_sensor_dropout", element="output"))
    run(st, 39)
    assert st.tcu.status(st._w_int, 1)["w_out_rpm"] > 0.0  # not yet: the edges stop only now
    run(st, 100)
    status = st.tcu.status(st._w_int, 1)
    assert status["w_out_rpm"] == 0.0
    assert status["w_in_rpm"] > 2000.0
    assert st.image.value("w_out_rad_s") == pytest.approx(100.0, rel=2e-3)  # type: ignore[union-attr]


def test_wrong_teeth_and_missing_tooth_reach_the_tcu(bench_params: BenchParams) -> None:
    cfg = load_config(overrides=ON)
    st = station(cfg, bench_params)
    st.apply(InjectFault(fault="sensor_wrong_teeth", element="input", value=1.1))
    st.apply(InjectFault(fault="sensor_missing_tooth", element="output"))
    speeds = run(st, 600)
    status = st.tcu.status(st._w_int, 1)
    assert status["w_in_rpm"] == pytest.approx(1.1 * speeds[-1][0] * RPM, rel=1e-3)
    # one tooth of 60 missing: the output reads up to 2 edges of ~40 low in a window
    outs = []
    for k in range(600, 800):
        st.cycle(k)
        outs.append(st.tcu.status(st._w_int, 1)["w_out_rpm"] / (st.last.w_out_rad_s * RPM))  # type: ignore[union-attr]
    assert 0.97 < min(outs) < 0.995
    assert st.tcu.gear == "?"  # the input reads 10 % high: no gear matches the ratio


def test_wheel_defects_need_sensors_on(bench_params: BenchParams) -> None:
    st = station(load_config(overrides=OFF), bench_params)
    with pytest.raises(InvalidValueError, match=r"need \[sensors\] on"):
        st.apply(InjectFault(fault="sensor_missing_tooth", element="output"))
    cfg = load_config(
        overrides={
            **OFF,
            "uut.defects": ([{"kind": "sensor_wrong_teeth", "element": "input"}], "t"),
        }
    )
    with pytest.raises(ConfigError) as info:
        station_parts(cfg, bench_params, FastBench(bench_params))
    assert info.value.field == "uut.defects.0"
    assert "needs [sensors] enabled = true" in info.value.reason


def test_a_reset_starts_the_sensors_steady_at_the_new_speeds(bench_params: BenchParams) -> None:
    st = station(load_config(overrides=ON), bench_params)
    run(st, 100)
    st.apply(Reset(gear="5", output_speed_rad_s=200.0))
    speeds = run(st, 3)
    status = st.tcu.status(st._w_int, 1)
    # no ramp from the old reading: the sensors restart as if long at the new speeds
    assert status["w_out_rpm"] == pytest.approx(speeds[-2][1] * RPM, rel=1e-3)
    assert status["w_in_rpm"] == pytest.approx(1.2106 * 200.0 * RPM, rel=1e-3)
