"""PLC rules at their edges: status word, actual values, limits, safe stop, reset, start.

Scanned at explicit times (binary fractions, so every difference and ramp step is exact);
expected values come from the rules in ``bench_server.plc.program`` and the parameters.
"""

from __future__ import annotations

import math

import pytest

from bench_server.plant.ports import PlantOutputs
from bench_server.plc.program import (
    ST_AT_SPEED,
    ST_ESTOP,
    ST_FAULT,
    ST_GUARD,
    ST_HEARTBEAT,
    ST_PUMP,
    ST_READY,
    ST_RUNNING,
    VALUE_NAMES,
    Fault,
    Mode,
    Plc,
    PlcInputs,
    PlcParams,
)

DT = 1.0 / 256  # scan period: binary, so t and the ramp steps add up exactly


def plant(
    w_in: float = 10.0,
    w_out: float = 8.0,
    t_in: float = 20.0,
    t_out: float = 30.0,
    oil: float = 80.0,
) -> PlantOutputs:
    return PlantOutputs(
        0.0, (0.0,) * 8, w_in, w_out, t_in, t_out, (0.0,) * 6, ("S1",) * 6, (0.0,) * 6,
        (0.0,) * 6, 0.0, 0.0, oil,
    )  # fmt: skip


class Bench:
    """A PLC, its commands and a scan clock that beats the heartbeat every scan."""

    def __init__(self, p: PlcParams | None = None, **cmd: float) -> None:
        self.plc = Plc(p or PlcParams())
        self.cmd = PlcInputs(**cmd)  # type: ignore[arg-type]
        self.t = 0.0

    def scan(self, out: PlantOutputs | None = None, n: int = 1, beat: bool = True):
        res = None
        for _ in range(n):
            if beat:
                self.cmd.heartbeat = (self.cmd.heartbeat + 1) & 0xFFFF
            res = self.plc.scan(self.t, self.cmd, out)
            self.t += DT
        return res


def running_at(speed: float, p: PlcParams | None = None) -> Bench:
    """RUNNING with the output speed set point ramped up to ``speed``."""
    b = Bench(p, drives_enable=True, output_speed_set_rad_s=speed)
    b.scan(plant(w_out=speed), n=3)
    assert b.plc.mode == Mode.RUNNING
    ramp = b.plc.p.speed_ramp_rad_s2 * DT
    b.scan(plant(w_out=speed), n=math.ceil(speed / ramp))
    assert b.plc.speed_sp == speed
    return b


# -- status word ---------------------------------------------------------------------


def test_status_word_of_a_plc_never_scanned_with_guard_open_and_pump_off_is_zero() -> None:
    plc = Plc()  # OFF, no heartbeat seen yet
    assert plc.status_word(PlcInputs(guard_closed=False, pump_on=False), None) == 0


def test_status_word_bits_per_mode() -> None:
    b = Bench(power_on=False)
    b.scan()
    hb = ST_HEARTBEAT  # beaten every scan: alive in every mode
    assert b.plc.mode == Mode.OFF
    assert b.plc.status_word(b.cmd, None) == ST_GUARD | ST_PUMP | hb
    b.cmd.power_on = True
    b.scan()
    assert b.plc.mode == Mode.STANDBY
    b.cmd.pump_on = False
    assert b.plc.status_word(b.cmd, None) == ST_GUARD | hb  # pump bit follows the command
    b.cmd.pump_on = True
    b.scan()
    assert b.plc.mode == Mode.READY
    assert b.plc.status_word(b.cmd, None) == ST_READY | ST_GUARD | ST_PUMP | hb
    b.cmd.drives_enable = True
    b.scan(plant(w_out=0.0))
    assert b.plc.mode == Mode.RUNNING
    run = ST_READY | ST_RUNNING | ST_GUARD | ST_PUMP | hb
    assert b.plc.status_word(b.cmd, plant(w_out=0.0)) == run | ST_AT_SPEED  # set point 0
    b.scan(plant(w_in=b.plc.p.max_input_speed_rad_s * 2))
    assert b.plc.mode == Mode.FAULT
    assert b.plc.status_word(b.cmd, plant()) == ST_FAULT | ST_GUARD | ST_PUMP | hb
    b.cmd.estop = True
    b.scan(plant())
    assert b.plc.mode == Mode.ESTOP
    assert b.plc.status_word(b.cmd, plant()) == ST_ESTOP | ST_GUARD | hb  # no pump in e-stop
    b.cmd.guard_closed = False
    assert b.plc.status_word(b.cmd, plant()) == ST_ESTOP | hb


def test_at_speed_within_the_configured_tolerance_inclusive() -> None:
    p = PlcParams(at_speed_tolerance_rad_s=2.0)
    b = running_at(100.0, p)
    sw = b.plc.status_word
    assert sw(b.cmd, plant(w_out=102.0)) & ST_AT_SPEED  # exactly the tolerance away
    assert sw(b.cmd, plant(w_out=98.0)) & ST_AT_SPEED
    assert not sw(b.cmd, plant(w_out=102.5)) & ST_AT_SPEED
    assert not sw(b.cmd, plant(w_out=97.5)) & ST_AT_SPEED
    assert not sw(b.cmd, None) & ST_AT_SPEED  # no measurement: not at speed


# -- actual values -------------------------------------------------------------------


def test_values_are_the_read_only_tags_taken_from_plc_and_plant() -> None:
    b = running_at(8.0)
    out = plant(w_in=11.5, w_out=8.5, t_in=-21.25, t_out=33.75)
    b.plc.oil_c = 55.5
    v = b.plc.values(b.cmd, out)
    assert list(v) == list(VALUE_NAMES)
    assert v == {
        "status_word": float(
            ST_READY | ST_RUNNING | ST_GUARD | ST_PUMP | ST_HEARTBEAT | ST_AT_SPEED
        ),
        "w_in_rad_s": 11.5,
        "w_out_rad_s": 8.5,
        "t_in_nm": -21.25,
        "t_out_nm": 33.75,
        "oil_temperature_c": 55.5,
        "fault_code": 0.0,
        "mode": float(Mode.RUNNING),
        "ready": 1.0,
        "running": 1.0,
        "drives_on": 1.0,
        "speed_sp_rad_s": 8.0,
        "torque_sp_nm": 0.0,
    }
    assert all(type(x) is float for x in v.values())


def test_values_without_plant_outputs_and_in_a_fault() -> None:
    b = running_at(8.0)
    b.scan(plant(w_out=b.plc.p.max_output_speed_rad_s + 1))
    b.scan(None, n=20)  # safe stop completed: set point 0, drives off
    v = b.plc.values(b.cmd, None)
    assert {k: v[k] for k in ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm")} == dict.fromkeys(
        ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm"), 0.0
    )
    assert v["status_word"] == float(ST_FAULT | ST_GUARD | ST_PUMP | ST_HEARTBEAT)
    assert (v["fault_code"], v["mode"]) == (float(Fault.OVERSPEED_OUT), float(Mode.FAULT))
    assert (v["ready"], v["running"], v["drives_on"], v["speed_sp_rad_s"]) == (0.0, 0.0, 0.0, 0.0)


def test_ready_value_is_set_in_ready_not_in_standby() -> None:
    b = Bench(guard_closed=False)
    b.scan(n=2)
    assert b.plc.mode == Mode.STANDBY
    assert (b.plc.values(b.cmd, None)["ready"], b.plc.values(b.cmd, None)["running"]) == (0, 0)
    b.cmd.guard_closed = True
    b.scan()
    assert b.plc.mode == Mode.READY
    assert (b.plc.values(b.cmd, None)["ready"], b.plc.values(b.cmd, None)["running"]) == (1, 0)


# -- interlock limits: a value at the limit is allowed, only beyond it trips ---------


@pytest.mark.parametrize(
    ("field", "limit", "fault"),
    [
        ("w_in", "max_input_speed_rad_s", Fault.OVERSPEED_IN),
        ("w_out", "max_output_speed_rad_s", Fault.OVERSPEED_OUT),
        ("t_in", "max_input_torque_nm", Fault.OVERTORQUE_IN),
        ("t_out", "max_output_torque_nm", Fault.OVERTORQUE_OUT),
    ],
)
def test_a_value_at_the_limit_runs_beyond_it_trips(field: str, limit: str, fault: Fault) -> None:
    b = running_at(8.0)
    at = getattr(b.plc.p, limit)
    scans = round(b.plc.p.torque_debounce_s / DT) + 2  # longer than the torque debounce
    b.scan(plant(**{field: -at}), n=scans)
    b.scan(plant(**{field: at}), n=scans)
    assert (b.plc.mode, b.plc.fault) == (Mode.RUNNING, Fault.NONE)
    b.scan(plant(**{field: math.nextafter(at, math.inf)}), n=scans)
    assert (b.plc.mode, b.plc.fault) == (Mode.FAULT, fault)


def test_oil_at_its_limit_runs_beyond_it_trips() -> None:
    p = PlcParams(max_oil_temperature_c=120.0)
    b = running_at(8.0, p)
    b.scan(plant(oil=120.0), n=50)
    assert b.plc.oil_c == 120.0
    assert (b.plc.mode, b.plc.fault) == (Mode.RUNNING, Fault.NONE)
    b.scan(plant(oil=math.nextafter(120.0, math.inf)))
    assert b.plc.oil_c > 120.0
    assert b.plc.fault == Fault.OIL_TEMPERATURE


def test_the_plc_reads_the_plants_oil_temperature_every_scan() -> None:
    b = running_at(8.0, PlcParams())
    for t in (20.0, 95.5, 61.25):
        b.scan(plant(oil=t))
        assert b.plc.oil_c == t
        assert b.plc.values(b.cmd, plant(oil=t))["oil_temperature_c"] == t


# -- safe stop -----------------------------------------------------------------------


def test_disable_ramps_down_at_the_stop_rate_and_returns_to_ready_below_zero_speed() -> None:
    p = PlcParams(stop_ramp_rad_s2=256.0, zero_speed_rad_s=1.0)  # 1 rad/s per scan
    b = running_at(4.0, p)
    b.cmd.drives_enable = False
    seen = []
    for _ in range(6):
        res = b.scan(None)
        seen.append((b.plc.mode, res.output_speed_set_rad_s, res.drives_enabled))
    run, ready = Mode.RUNNING, Mode.READY
    assert seen == [
        (run, 3.0, True),
        (run, 2.0, True),
        (run, 1.0, True),  # at zero speed: not below it, the drives hold
        (run, 0.0, False),  # the mode still saw 1.0 at the start of this scan
        (ready, 0.0, False),
        (ready, 0.0, False),
    ]


def test_the_drives_stay_on_until_the_output_shaft_really_stops() -> None:
    p = PlcParams(zero_speed_rad_s=1.0)  # drives off below 1 rad/s set point and 5 rad/s shaft
    b = running_at(8.0, p)
    b.cmd.drives_enable = False
    b.scan(plant(w_out=8.0), n=20)  # the set point is 0 after 8/(400/256) scans
    assert b.plc.speed_sp == 0.0
    b.scan(plant(w_out=10.0))
    assert b.plc.drives_on
    b.scan(plant(w_out=-5.0))  # exactly five times the zero speed: still turning
    assert b.plc.drives_on
    res = b.scan(plant(w_out=-4.5))
    assert res.drives_enabled is False
    assert b.plc.values(b.cmd, None)["drives_on"] == 0.0


def test_a_trip_with_the_shaft_already_slow_keeps_braking_the_set_point() -> None:
    b = running_at(100.0)
    res = b.scan(plant(w_in=b.plc.p.max_input_speed_rad_s + 1, w_out=0.0))
    assert b.plc.mode == Mode.FAULT
    step = b.plc.p.stop_ramp_rad_s2 * DT
    assert res.output_speed_set_rad_s == 100.0 - step
    assert res.drives_enabled  # the set point is far from zero


def test_without_plant_values_only_the_set_point_decides() -> None:
    p = PlcParams(zero_speed_rad_s=0.125, stop_ramp_rad_s2=256.0)
    b = running_at(2.0, p)
    b.cmd.drives_enable = False
    b.scan(None, n=2)
    assert b.plc.speed_sp == 0.0
    assert not b.plc.drives_on


# -- reset ---------------------------------------------------------------------------


def test_reset_is_refused_while_the_overspeed_persists() -> None:
    b = running_at(8.0)
    fast = plant(w_in=b.plc.p.max_input_speed_rad_s + 1)
    b.scan(fast)
    assert b.plc.fault == Fault.OVERSPEED_IN
    b.cmd.reset = True
    b.scan(fast)
    assert (b.plc.mode, b.plc.fault) == (Mode.FAULT, Fault.OVERSPEED_IN)
    b.cmd.reset = False
    b.scan(plant())
    b.cmd.reset = True
    b.scan(plant())
    assert (b.plc.mode, b.plc.fault) == (Mode.STANDBY, Fault.NONE)


def test_reset_is_refused_while_the_overtorque_persists() -> None:
    b = running_at(8.0)
    over = plant(t_out=b.plc.p.max_output_torque_nm * 2)
    b.scan(over, n=round(b.plc.p.torque_debounce_s / DT) + 1)
    assert b.plc.fault == Fault.OVERTORQUE_OUT
    b.cmd.reset = True
    b.scan(over)
    assert (b.plc.mode, b.plc.fault) == (Mode.FAULT, Fault.OVERTORQUE_OUT)


def test_a_held_reset_is_one_edge() -> None:
    b = running_at(8.0)
    fast = plant(w_in=b.plc.p.max_input_speed_rad_s + 1)
    b.scan(fast)
    b.cmd.reset = True
    b.scan(fast)  # the edge, refused: the cause is present
    b.scan(plant(), n=5)  # cause gone, reset still held: no new edge
    assert (b.plc.mode, b.plc.fault) == (Mode.FAULT, Fault.OVERSPEED_IN)


# -- start ---------------------------------------------------------------------------


def test_start_drives_the_pump_as_commanded_except_in_estop() -> None:
    out = Plc().start(0.0, PlcInputs())
    assert out.pump_on is True
    out = Plc().start(0.0, PlcInputs(pump_on=False))
    assert out.pump_on is False
    plc = Plc()
    out = plc.start(0.0, PlcInputs(estop=True))
    assert plc.mode == Mode.ESTOP
    assert out.pump_on is False


def test_the_pump_follows_its_command_while_scanning() -> None:
    b = Bench()
    assert b.scan().pump_on is True
    b.cmd.pump_on = False
    assert b.scan().pump_on is False


# -- ramps ---------------------------------------------------------------------------


def test_set_points_ramp_at_the_configured_rates_per_scan() -> None:
    p = PlcParams(speed_ramp_rad_s2=128.0, torque_ramp_nm_s=512.0)  # 0.5 rad/s, 2 N*m per scan
    b = Bench(p, drives_enable=True, output_speed_set_rad_s=3.0, input_torque_set_nm=-5.0)
    b.scan(n=2)
    assert b.plc.mode == Mode.READY
    got = [b.scan() for _ in range(8)]
    assert [o.output_speed_set_rad_s for o in got] == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.0, 3.0]
    assert [o.input_torque_set_nm for o in got] == [-2.0, -4.0, -5.0, -5.0, -5.0, -5.0, -5.0, -5.0]
    b.cmd.output_speed_set_rad_s, b.cmd.input_torque_set_nm = 2.25, 1.0
    got = [b.scan() for _ in range(4)]
    assert [o.output_speed_set_rad_s for o in got] == [2.5, 2.25, 2.25, 2.25]
    assert [o.input_torque_set_nm for o in got] == [-3.0, -1.0, 1.0, 1.0]
