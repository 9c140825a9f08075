"""The HMI's stream, sans I/O: samples, timing batches, the shift capture, request rates."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

from bench_server.io import hmi_stream
from bench_server.io.hmi_stream import PRE_S, QUIET_S, ShiftCapture, TimingBatch
from bench_server.plant.ports import PlantOutputs

NAMES = ("A", "B", "C")


def out(t: float, states: tuple[str, ...], p: tuple[float, ...] = (0.0, 0.0, 0.0),
        slip: tuple[float, ...] = (0.0, 0.0, 0.0), w_in: float = 1.0) -> PlantOutputs:  # fmt: skip
    return PlantOutputs(
        t_s=t, shaft_speeds_rad_s=(w_in, 2.0), w_in_rad_s=w_in, w_out_rad_s=2.0, t_in_nm=3.0,
        t_out_nm=4.0, pressures_bar=p, actuator_states=states, slip_rad_s=slip,
        element_torque_nm=(0.0, 0.0, 0.0), loss_power_w=0.0, kinetic_energy_j=0.0,
    )  # fmt: skip


def test_sample_message_rounds_below_what_the_pages_show() -> None:
    o = out(1.23456789, ("S1", "S3", "S2"), (1.23456, 2.0, 3.0), w_in=231.4814999)
    m = hmi_stream.sample_message(o, 40, False, "3")
    assert m == {
        "type": "sample", "k": 40, "t": 1.2346, "paused": False, "w_in": 231.481,
        "w_out": 2.0, "t_in": 3.0, "t_out": 4.0, "gear": "3", "p": [1.235, 2.0, 3.0],
        "a": ["S1", "S3", "S2"], "oil": 80.0, "line": 20.0, "park": "out",
    }  # fmt: skip


def test_dumps_turns_nan_into_null() -> None:
    assert hmi_stream.dumps({"a": 1.5}) == '{"a":1.5}'
    assert json.loads(hmi_stream.dumps({"a": [math.nan, 1.0], "b": {"c": math.inf}})) == {
        "a": [None, 1.0],
        "b": {"c": None},
    }


def test_timing_batch() -> None:
    b = TimingBatch()
    for i in range(3):
        b.add(SimpleNamespace(index=10 + i, latency_ns=1500 * i, exec_ns=200_000, overrun=i == 2,
                              skipped=0))  # fmt: skip
    assert len(b) == 3
    assert b.take() == {
        "type": "timing", "k0": 10, "lat_us": [0.0, 1.5, 3.0], "exec_us": [200.0] * 3,
        "overrun": [0, 0, 1], "skipped": [0, 0, 0],
    }  # fmt: skip
    assert len(b) == 0
    assert b.k0 is None


def run(cap: ShiftCapture, rows: list[tuple[float, tuple[str, ...], tuple[float, ...]]],
        gear: str | None = "3") -> list[dict]:  # fmt: skip
    done = []
    for t, states, slip in rows:
        shift = cap.update(out(t, states, slip=slip, p=(t, 2 * t, 3 * t)), gear)
        if shift is not None:
            done.append(shift)
    return done


def test_a_shift_from_its_first_change_until_quiet() -> None:
    cap = ShiftCapture(NAMES, 0.001)
    before, during, after = ("S3", "S1", "S3"), ("S4", "S2", "S3"), ("S1", "S3", "S3")
    rows = [(k * 1e-3, before, (0.0, 5.0, 0.0)) for k in range(500)]
    rows += [(k * 1e-3, during, (0.0, 5.0, 0.0)) for k in range(500, 600)]
    rows += [(k * 1e-3, after, (3.0, 0.5, 0.0)) for k in range(600, 600 + 700)]
    shifts = run(cap, rows)
    assert len(shifts) == 1
    assert cap.shifts == 1
    s = shifts[0]
    # B joined at 0.5 s, A left at 0.6 s; quiet 0.6 s after the last change
    assert (s["from"], s["to"], s["off"], s["on"]) == ("3", "3", "A", "B")  # the TCU's

    assert s["t0_s"] == 0.5
    assert s["t_ms"][0] == -PRE_S * 1e3
    assert s["t_ms"][-1] == round((0.6 + QUIET_S - 0.5) * 1e3, 3)
    assert s["sync_ms"] == 100.0  # B's slip below 1 rad/s from 0.6 s on
    assert s["p"]["B"][0] == round(2 * (0.5 - PRE_S), 4)
    assert cap.last is s


def test_the_gears_of_a_shift_are_the_engaged_sets() -> None:
    gears = {frozenset({"A", "C"}): "1", frozenset({"B", "C"}): "2"}
    cap = ShiftCapture(NAMES, 0.001, gears)
    rows = [(k * 1e-3, ("S3", "S1", "S3"), (0.0,) * 3) for k in range(300)]
    rows += [(k * 1e-3, ("S1", "S3", "S3"), (0.0,) * 3) for k in range(300, 1000)]
    (s,) = run(cap, rows, gear=None)
    assert (s["from"], s["to"], s["off"], s["on"]) == ("1", "2", "A", "B")


def test_a_reset_is_no_shift() -> None:
    cap = ShiftCapture(NAMES, 0.001)
    rows = [(k * 1e-3, ("S3", "S1", "S1"), (0.0,) * 3) for k in range(300)]
    rows += [(k * 1e-3, ("S1", "S3", "S1"), (0.0,) * 3) for k in range(0, 1000)]  # t back to 0
    assert run(cap, rows) == []
    assert cap.last is None


def test_counters_and_rates() -> None:
    st = {"plc": {"fieldbus": {"ModbusEndpoint": {"reads": 10, "writes": 5}}},
          "can": {"rx": 7, "tx": 100}, "telemetry_sent": 3}  # fmt: skip
    c = hmi_stream.counters(st)
    assert c == {"modbus": 15.0, "can_rx": 7.0, "can_tx": 100.0, "telemetry": 3.0}
    later = {**c, "modbus": 35.0, "can_tx": 300.0}
    assert hmi_stream.rates(c, later, 2.0) == {
        "modbus": 10.0,
        "can_rx": 0.0,
        "can_tx": 100.0,
        "telemetry": 0.0,
    }
    assert hmi_stream.rates(c, later, 0.0) == {}
