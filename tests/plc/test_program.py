"""Bench PLC under a manual clock: every mode transition, interlocks, watchdog, ramps."""

from __future__ import annotations

from dataclasses import replace

import pytest

from bench_server.plant.ports import PlantOutputs
from bench_server.plc.program import ST_AT_SPEED, ST_RUNNING, Fault, Mode, Plc, PlcInputs, PlcParams

DT = 1e-3


def plant(
    w_in: float = 100.0,
    w_out: float = 100.0,
    t_in: float = 50.0,
    t_out: float = 50.0,
    oil: float = 80.0,
) -> PlantOutputs:
    return PlantOutputs(
        0.0,
        (0.0,) * 8,
        w_in,
        w_out,
        t_in,
        t_out,
        (0.0,) * 6,
        ("S1",) * 6,
        (0.0,) * 6,
        (0.0,) * 6,
        0.0,
        0.0,
        oil,
    )


class Clock:
    def __init__(self) -> None:
        self.t = 0.0
        self.beat = 0

    def scan(
        self,
        plc: Plc,
        cmd: PlcInputs,
        out: PlantOutputs | None = None,
        n: int = 1,
        beat: bool = True,
    ):
        res = None
        for _ in range(n):
            if beat:
                self.beat += 1
            cmd.heartbeat = self.beat
            res = plc.scan(self.t, cmd, out)
            self.t += DT
        return res


def running(clock: Clock) -> tuple[Plc, PlcInputs]:
    plc = Plc()
    cmd = PlcInputs(drives_enable=True, output_speed_set_rad_s=100.0, input_torque_set_nm=50.0)
    clock.scan(plc, cmd, plant(), n=3)
    assert plc.mode == Mode.RUNNING
    return plc, cmd


def test_off_standby_ready_running_and_back() -> None:
    c, plc = Clock(), Plc()
    cmd = PlcInputs(power_on=False)
    c.scan(plc, cmd)
    assert plc.mode == Mode.OFF
    cmd.power_on = True
    c.scan(plc, cmd)
    assert plc.mode == Mode.STANDBY
    c.scan(plc, cmd)
    assert plc.mode == Mode.READY
    cmd.drives_enable = True
    c.scan(plc, cmd)
    assert plc.mode == Mode.RUNNING
    cmd.drives_enable = False
    c.scan(plc, cmd, plant(w_out=0.0))
    assert plc.mode == Mode.READY  # set point was zero already
    cmd.pump_on = False
    c.scan(plc, cmd)
    assert plc.mode == Mode.STANDBY
    cmd.power_on = False
    c.scan(plc, cmd)
    assert plc.mode == Mode.OFF


def test_standby_waits_for_guard_and_pump() -> None:
    c, plc = Clock(), Plc()
    cmd = PlcInputs(guard_closed=False)
    c.scan(plc, cmd, n=3)
    assert plc.mode == Mode.STANDBY
    cmd.guard_closed = True
    cmd.pump_on = False
    c.scan(plc, cmd, n=2)
    assert plc.mode == Mode.STANDBY
    cmd.pump_on = True
    c.scan(plc, cmd)
    assert plc.mode == Mode.READY
    cmd.guard_closed = False
    c.scan(plc, cmd)
    assert plc.mode == Mode.STANDBY  # guard opened while not running: no fault


def test_set_points_ramp() -> None:
    c = Clock()
    plc, cmd = running(c)  # the scan that entered RUNNING ramped once already
    p = plc.p
    speed_step, torque_step = p.speed_ramp_rad_s2 * DT, p.torque_ramp_nm_s * DT
    assert plc.speed_sp == pytest.approx(speed_step, abs=1e-9)
    assert plc.torque_sp == pytest.approx(torque_step, abs=1e-9)
    out = c.scan(plc, cmd, plant(), n=100)  # start + rate * elapsed scans, 0 -> 100 rad/s
    assert out.output_speed_set_rad_s == pytest.approx(101 * speed_step, abs=1e-6)
    n_torque = round(cmd.input_torque_set_nm / torque_step)  # scans to reach 50 N*m
    assert n_torque < 101
    assert out.input_torque_set_nm == cmd.input_torque_set_nm  # reached, and held exactly
    n_speed = round(cmd.output_speed_set_rad_s / speed_step)  # scans to reach 100 rad/s
    out = c.scan(plc, cmd, plant(), n=n_speed - 101 - 1)  # one scan short of the set point
    assert out.output_speed_set_rad_s == pytest.approx(100.0 - speed_step, abs=1e-6)
    out = c.scan(plc, cmd, plant())
    assert out.output_speed_set_rad_s == 100.0  # clamped at the set point, no overshoot


@pytest.mark.parametrize(
    ("out", "fault"),
    [
        (plant(w_in=800.0), Fault.OVERSPEED_IN),
        (plant(w_out=-700.0), Fault.OVERSPEED_OUT),
        (plant(t_in=500.0), Fault.OVERTORQUE_IN),
        (plant(t_out=-4000.0), Fault.OVERTORQUE_OUT),
    ],
)
def test_interlocks_trip_a_safe_stop(out: PlantOutputs, fault: Fault) -> None:
    c = Clock()
    plc, cmd = running(c)
    c.scan(plc, cmd, plant(), n=600)
    torque = fault in (Fault.OVERTORQUE_IN, Fault.OVERTORQUE_OUT)
    if torque:  # debounced: one scan short of the debounce time still runs
        c.scan(plc, cmd, out, n=round(plc.p.torque_debounce_s / DT))
        assert plc.mode == Mode.RUNNING
    res = c.scan(plc, cmd, out)
    assert plc.mode == Mode.FAULT
    assert plc.fault == fault
    assert res.input_torque_set_nm == 0.0
    assert res.drives_enabled  # still braking the output to standstill
    sp = [c.scan(plc, cmd, plant()).output_speed_set_rad_s for _ in range(300)]
    assert sp == sorted(sp, reverse=True)  # ramps down
    assert sp[-1] == 0.0
    res = c.scan(plc, cmd, plant(w_out=0.0))
    assert not res.drives_enabled


def test_guard_opened_while_running_faults() -> None:
    c = Clock()
    plc, cmd = running(c)
    cmd.guard_closed = False
    c.scan(plc, cmd, plant())
    assert plc.mode == Mode.FAULT
    assert plc.fault == Fault.GUARD_OPEN


def test_heartbeat_watchdog() -> None:
    c = Clock()
    plc, cmd = running(c)
    c.scan(plc, cmd, plant(), n=900, beat=False)  # 0.9 s without a change: still fine
    assert plc.mode == Mode.RUNNING
    c.scan(plc, cmd, plant(), n=200, beat=False)
    assert plc.mode == Mode.FAULT
    assert plc.fault == Fault.HEARTBEAT
    cmd.reset = True
    c.scan(plc, cmd, plant(), beat=False)
    assert plc.mode == Mode.FAULT  # cause still present: the heartbeat is dead
    cmd.reset = False
    c.scan(plc, cmd, plant())
    cmd.reset = True
    c.scan(plc, cmd, plant())
    assert plc.mode == Mode.STANDBY
    assert plc.fault == Fault.NONE


def test_heartbeat_lost_in_ready_faults() -> None:
    c, plc = Clock(), Plc()
    cmd = PlcInputs()
    c.scan(plc, cmd, n=3)
    assert plc.mode == Mode.READY
    c.scan(plc, cmd, n=1100, beat=False)
    assert plc.fault == Fault.HEARTBEAT


def test_estop_latches_and_needs_a_reset() -> None:
    c = Clock()
    plc, cmd = running(c)
    cmd.estop = True
    res = c.scan(plc, cmd, plant())
    assert plc.mode == Mode.ESTOP
    assert plc.fault == Fault.ESTOP
    assert not res.pump_on
    cmd.estop = False
    c.scan(plc, cmd, plant(), n=10)
    assert plc.mode == Mode.ESTOP  # released, but latched
    cmd.reset = True
    c.scan(plc, cmd, plant())
    assert plc.mode == Mode.STANDBY
    c.scan(plc, cmd, plant(), n=5)
    assert plc.mode == Mode.READY  # drives_enable still set, but no restart by the reset alone
    cmd.drives_enable = False
    c.scan(plc, cmd, plant())
    cmd.drives_enable = True
    c.scan(plc, cmd, plant())
    assert plc.mode == Mode.RUNNING


def test_oil_temperature_model_and_interlock() -> None:
    c = Clock()
    plc, cmd = running(c)
    for t in (40.0, 90.0, 119.9):  # the plant's sump warming up
        c.scan(plc, cmd, plant(oil=t), n=10)
    assert plc.mode == Mode.RUNNING
    c.scan(plc, cmd, plant(oil=120.5))  # past the 120 C interlock
    assert plc.fault == Fault.OIL_TEMPERATURE
    assert plc.oil_c > plc.p.max_oil_temperature_c


def test_status_word_bits() -> None:
    c = Clock()
    plc, cmd = running(c)
    c.scan(plc, cmd, plant(), n=700)
    sw = plc.status_word(cmd, plant(w_out=100.0))
    assert sw & ST_RUNNING
    assert sw & ST_AT_SPEED
    assert not plc.status_word(cmd, plant(w_out=50.0)) & ST_AT_SPEED


def test_fault_reset_does_not_restart_the_drives() -> None:
    c = Clock()
    plc, cmd = running(c)
    c.scan(plc, cmd, plant(w_in=800.0))
    assert plc.mode == Mode.FAULT
    cmd.reset = True
    c.scan(plc, cmd, plant())
    cmd.reset = False
    res = c.scan(plc, cmd, plant(w_out=0.0), n=20)
    assert plc.mode == Mode.READY
    assert not res.drives_enabled
    assert PlcParams().heartbeat_timeout_s == 1.0


def test_a_torque_peak_shorter_than_the_debounce_is_no_fault() -> None:
    c = Clock()
    plc, cmd = running(c)
    for _ in range(5):  # five shift-like peaks of 40 ms, 100 ms apart
        c.scan(plc, cmd, plant(t_in=900.0), n=40)
        c.scan(plc, cmd, plant(), n=60)
    assert plc.mode == Mode.RUNNING
    plc0 = Plc(replace(PlcParams(), torque_debounce_s=0.0))  # no debounce: the first trips
    c0 = Clock()
    c0.scan(plc0, cmd, plant(), n=3)
    c0.scan(plc0, cmd, plant(t_in=900.0))
    assert plc0.fault == Fault.OVERTORQUE_IN


def test_heartbeat_armed_by_its_first_change() -> None:
    c = Clock()
    plc = Plc(replace(PlcParams(), heartbeat_on_first_change=True))
    cmd = PlcInputs(drives_enable=True, output_speed_set_rad_s=50.0)
    c.scan(plc, cmd, plant(), n=3, beat=False)
    assert plc.mode == Mode.RUNNING
    c.scan(plc, cmd, plant(), n=5000, beat=False)  # nobody beats: not watched, keeps running
    assert plc.mode == Mode.RUNNING
    assert not plc.watching
    assert not plc.status_word(cmd, plant()) & 0x40
    c.scan(plc, cmd, plant(), n=10)  # an automation starts beating: armed for good
    assert plc.watching
    assert plc.status_word(cmd, plant()) & 0x40
    c.scan(plc, cmd, plant(), n=1100, beat=False)
    assert plc.mode == Mode.FAULT
    assert plc.fault == Fault.HEARTBEAT


def test_start_takes_the_set_points_without_ramps() -> None:
    plc = Plc()
    cmd = PlcInputs(drives_enable=True, output_speed_set_rad_s=100.0, input_torque_set_nm=50.0)
    out = plc.start(0.0, cmd)
    assert plc.mode == Mode.RUNNING
    assert (out.drives_enabled, out.output_speed_set_rad_s, out.input_torque_set_nm) == (
        True,
        100.0,
        50.0,
    )
    idle = Plc()
    out = idle.start(0.0, PlcInputs(drives_enable=False, output_speed_set_rad_s=100.0))
    assert idle.mode == Mode.READY
    assert not out.drives_enabled
    assert out.output_speed_set_rad_s == 0.0
    closed = Plc()
    out = closed.start(0.0, PlcInputs(guard_closed=False, drives_enable=True))
    assert closed.mode == Mode.STANDBY  # the guard is open: no drives
    assert not out.drives_enabled
