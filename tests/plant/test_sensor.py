"""The pulse-wheel speed sensor against hand-computed edges, and its defects.

At constant speed ``w`` from angle 0, edge ``m`` of a ``z``-tooth wheel (both edges per
tooth) comes at ``m * 2 pi / (2 z w)``; the counter stamps it to 1 us, and every sample period
``T`` turns the edges of the window into ``2 pi k / (2 z dt)`` (``k`` intervals since the last
edge of the previous window), the output being the mean of the last three samples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench_server.plant.defects import Defect
from bench_server.plant.models.pure import uncompiled
from bench_server.plant.models.sensor import (
    S_N,
    S_T_FIRST,
    S_T_LAST,
    initial_state,
    speed_sensor,
    speed_sensor_trace,
)
from bench_server.plant.sensors import Sensing, SensingParams, SensorParams, measure

RPM = 2.0 * math.pi / 60.0
H = 1e-3  # the plant cycle
TCU = SensorParams(60, 0.02, 3, True)


def run(sp: SensorParams, w: float, n: int) -> np.ndarray:
    """The sensor's outputs over ``n`` cycles at constant ``w`` (steady before, angle 0)."""
    return measure(sp, np.full(n + 1, w), H)


def oracle(sp: SensorParams, w: float, n: int) -> list[float]:
    """The outputs over ``n`` cycles, from the edge times computed in closed form."""
    z, t_us = sp.teeth, round(sp.sample_period_s * 1e6)
    edge_us = 2.0 * math.pi / (2 * z * abs(w)) * 1e6
    ring = [abs(w)] * sp.average_samples
    # the edges are where floor(e) changes: backwards from e = 0 the first is at once
    out, t_ref, m = [], None, (0 if w < 0 else 1)
    value = ring[-1]
    for k in range(1, n + 1):
        end = k * 1000
        if end % t_us == 0:
            stamps = []
            while m * edge_us <= end:
                stamps.append(round(m * edge_us))
                m += 1
            if t_ref is not None:
                sample = 2 * math.pi * len(stamps) / (2 * z * (stamps[-1] - t_ref) * 1e-6)
            else:
                sample = 2 * math.pi * (len(stamps) - 1) / (2 * z * (stamps[-1] - stamps[0]) * 1e-6)
            t_ref = stamps[-1]
            ring = [*ring[1:], sample]
            value = sum(ring) / len(ring)
        out.append(math.copysign(value, w))
    return out


@pytest.mark.parametrize("w", [100.0, 1500 * RPM, 523.0, -100.0, 20.0])
def test_constant_speed_against_the_hand_computed_edges(w: float) -> None:
    edge_us = 2.0 * math.pi / (120 * abs(w)) * 1e6
    fracs = [(m * edge_us) % 1.0 for m in range(1, round(0.2e6 / edge_us) + 1)]
    assert all(abs(f - 0.5) > 1e-6 for f in fracs)  # no stamp on a rounding tie
    got = run(TCU, w, 200)
    assert got.tolist() == pytest.approx(oracle(TCU, w, 200), rel=1e-12, abs=0.0)


def test_edge_count_and_stamps_within_a_window() -> None:
    w = 1000 * RPM  # 2000 edges/s: one every 500 us exactly
    p = TCU.array()
    s = initial_state(p, w, 0.0)
    for k in range(7):
        speed_sensor(p, s, w, w, k * H, H)
    assert (s[S_N], s[S_T_FIRST], s[S_T_LAST]) == (14.0, 500.0, 7000.0)
    assert (run(TCU, w, 200) / RPM).tolist() == pytest.approx([1000.0] * 200, rel=1e-14)


def test_the_quantum_is_one_microsecond_over_the_window() -> None:
    w = 1500 * RPM  # an edge every 333.3 us: stamps 333, 667, 1000, ...
    got = run(TCU, w, 400)
    first_sample = 2 * math.pi * 59 / (120 * (20000 - 333) * 1e-6)  # no previous edge yet
    assert got[19] == pytest.approx((2 * w + first_sample) / 3, rel=1e-13)
    dev = np.abs(got / w - 1.0)
    assert 0.0 < dev.max() <= TCU.quantum(w)
    assert TCU.quantum(w) == pytest.approx(1e-6 / 0.02, rel=1e-3)


def test_below_the_minimum_speed_the_sensor_reads_zero() -> None:
    w_min = 2 * math.pi / (120 * 0.04)  # one edge per 2 T = 40 ms: 1.309 rad/s = 12.5 rpm
    assert w_min == TCU.min_speed_rad_s()
    slow = run(TCU, 0.99 * w_min, 400)
    assert slow[-100:].tolist() == [0.0] * 100
    fast = run(TCU, 1.01 * w_min, 400)
    assert fast[-100:] == pytest.approx(1.01 * w_min, rel=1e-3)


def test_a_stopped_shaft_reads_zero_after_two_periods_and_the_mean() -> None:
    w = np.concatenate([np.full(101, 100.0), np.zeros(200)])
    got = measure(TCU, w, H)
    assert got[99] == pytest.approx(100.0, rel=1e-4)
    # last edge at 100 ms; 0 from the sample at 160 ms (> 40 ms without), mean of 3 at 200 ms
    assert 0.0 < got[159] < 0.7 * got[158]  # one zero sample in the mean
    assert got[198] > 0.0
    assert got[199:].tolist() == [0.0] * 101


@pytest.mark.parametrize("direction", [True, False])
def test_direction_gives_the_sign(direction: bool) -> None:
    sp = SensorParams(60, 0.02, 3, direction)
    w = np.concatenate([np.full(200, 100.0), np.linspace(100.0, -100.0, 200), np.full(200, -100.0)])
    got = measure(sp, w, H)
    assert got[190] == pytest.approx(100.0, rel=1e-4)
    assert got[-1] == pytest.approx(-100.0 if direction else 100.0, rel=1e-4)


def test_dropout_gives_no_edges() -> None:
    got = run(SensorParams(60, 0.02, 3, True, dropout=True), 100.0, 200)
    # the steady start holds nothing: no edge ever, the first sample reads 0
    assert got[19:].tolist() == [0.0] * 181


def test_missing_tooth_drops_its_two_edges_once_per_revolution() -> None:
    w = 1000 * RPM  # one revolution = 60 ms = three windows of 40 edges
    got = run(SensorParams(60, 0.02, 3, True, missing_teeth=1), w, 300) / RPM
    # edges 120 and 121 (60.0 and 60.5 ms) are missing: the window to 60 ms ends at 59.5 ms
    # (39 intervals in 19.5 ms: exact), the next counts 39 intervals in 20.5 ms
    assert got[:79].tolist() == pytest.approx([1000.0] * 79, rel=1e-13)
    low = (1000.0 + 1000.0 + 1000.0 * 39 / 41) / 3
    assert got[79] == pytest.approx(low, rel=1e-13)
    assert got.min() == pytest.approx(low, rel=1e-13)


def test_wrong_teeth_scale_the_reading() -> None:
    w = 100.0
    got = run(SensorParams(60, 0.02, 3, True, real_teeth=66), w, 200)
    assert got[-1] == pytest.approx(1.1 * w, rel=1e-4)


def test_compiled_equals_uncompiled_on_a_ramp_through_zero() -> None:
    w = np.concatenate([np.linspace(0.0, 300.0, 150), np.linspace(300.0, -50.0, 150)])
    p = SensorParams(60, 0.02, 3, True, missing_teeth=1).array()
    fast = speed_sensor_trace(p, initial_state(p, 0.0, 0.0), w, 0.0, H)
    slow = uncompiled(speed_sensor_trace)(p, initial_state(p, 0.0, 0.0), w, 0.0, H)
    assert np.array_equal(fast, slow)
    assert np.any(fast != 0.0)


def test_sensing_takes_the_unit_s_sensor_defects() -> None:
    enc = SensorParams(1024, 1e-3)
    sensing = Sensing(SensingParams((TCU, TCU, TCU), enc), H)
    defects = [
        Defect("sensor_wrong_teeth", "input", 1.1),
        Defect("speed_sensor_dropout", "output"),
        Defect("sensor_missing_tooth", "intermediate", 2.0),
        Defect("weak_clutch", "K81", 0.7),  # not a sensor's
    ]
    sp = sensing.good.with_defects(defects)
    assert sp.tcu[0].real_teeth == 66
    assert sp.tcu[1].dropout
    assert sp.tcu[2].missing_teeth == 2
    assert sp.encoder == enc  # the encoders are the bench's
    sensing.set_defects(defects)
    w = (100.0, 50.0, 80.0, 100.0, 50.0)
    sensing.update(w, 0.0)
    for k in range(200):
        vals = sensing.update(w, (k + 1) * H)
    assert vals[0] == pytest.approx(110.0, rel=1e-4)
    assert vals[1] == 0.0
    assert vals[2] == pytest.approx(80.0, rel=0.05)
    assert vals[3:] == pytest.approx((100.0, 50.0), rel=2e-3)


def test_building_the_sensing_compiles_its_kernel_before_the_first_cycle() -> None:
    """A fresh interpreter: after Sensing() the bank has a compiled signature (no first-cycle
    compile, which took ~1 s on a fresh install and overran the first timed cycles)."""
    import subprocess
    import sys

    code = (
        "from bench_server.config import load_config\n"
        "from bench_server.config.plant import load_bench_params\n"
        "from bench_server.config.station import station_parts\n"
        "from bench_server.plant.models.sensor import speed_sensor_bank\n"
        "cfg = load_config(None)\n"
        "parts = station_parts(cfg, load_bench_params(cfg), None, None)\n"
        "from bench_server.plant.sensors import Sensing\n"
        "assert not speed_sensor_bank.signatures\n"
        "Sensing(parts.sensing, 0.001)\n"
        "print(len(speed_sensor_bank.signatures))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"
