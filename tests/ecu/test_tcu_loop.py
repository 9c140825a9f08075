"""TCU in closed loop with the compiled plant: gear estimate, timeout, DTCs, the shift routine."""

from __future__ import annotations

import struct
from dataclasses import replace
from typing import TYPE_CHECKING

import pytest

from bench_server.ecu.dtc import CONFIRMED, TEST_FAILED, Dtc
from bench_server.ecu.tcu import Tcu, TcuCommand
from bench_server.ecu.uds.server import UdsServer
from bench_server.plant.effects import EffectsParams
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs, PlantOutputs
from tests.ecu.conftest import unlock

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

DT = 1e-3


def gear_command(tcu: Tcu, gear: str, bar: float = 12.0) -> TcuCommand:
    els = tcu.p.gears[gear]
    return TcuCommand(tuple(bar if n in els else 0.0 for n in tcu.p.elements))


class Loop:
    def __init__(self, params: BenchParams, tcu: Tcu, gear: str = "3") -> None:
        self.plant = FastBench(params)
        self.plant.reset(gear, 100.0, 12.0)
        self.tcu = tcu
        self.t = 0.0
        self.out = None

    def cycle(self, command: TcuCommand | None, uds: UdsServer | None = None) -> list[bytes]:
        sent = uds.poll(self.t, self.out) if uds is not None else []
        valves, pump = self.tcu.step(self.t, command, self.out)
        self.out = self.plant.step(PlantInputs(valves, pump, True, 50.0, 100.0))
        self.t += DT
        return sent


def test_valve_commands_follow_the_calibration(tcu: Tcu) -> None:
    assert tcu.current_ma(8.0) == 500.0
    assert tcu.current_ma(-1.0) == 0.0
    assert tcu.current_ma(99.0) == 1000.0


def test_gear_estimate_and_command_timeout(bench_params: BenchParams, tcu: Tcu) -> None:
    loop = Loop(bench_params, tcu)
    for _ in range(200):
        loop.cycle(gear_command(tcu, "3"))
    assert tcu.gear == "3"
    assert not tcu.timed_out
    for _ in range(40):  # commands stop arriving: 30 ms timeout
        loop.cycle(None)
    assert tcu.timed_out
    assert set(tcu.commanded_bar()) == {0.0}
    assert (
        tcu.dtcs.status[Dtc.COMMAND_TIMEOUT] & (TEST_FAILED | CONFIRMED) == TEST_FAILED | CONFIRMED
    )
    loop.cycle(gear_command(tcu, "3"))
    assert not tcu.timed_out
    assert tcu.dtcs.status[Dtc.COMMAND_TIMEOUT] & TEST_FAILED == 0  # passed again, still confirmed
    assert tcu.dtcs.status[Dtc.COMMAND_TIMEOUT] & CONFIRMED


def test_pressure_out_of_range_dtc(bench_params: BenchParams, tcu: Tcu) -> None:
    # the ideal bench's oil supply is the pump command alone (the real one has a mechanical
    # pump turning with the input: tests/plant/test_effects.py)
    loop = Loop(replace(bench_params, effects=EffectsParams()), tcu)
    for _ in range(800):  # no oil pump: commanded pressure never builds
        sent = gear_command(tcu, "3")
        loop.cycle(TcuCommand(sent.pressure_bar, pump_enable=False))
    assert tcu.dtcs.status[Dtc.PRESSURE_OUT_OF_RANGE] & TEST_FAILED


def test_overlap_shift_routine_end_to_end(bench_params: BenchParams, tcu: Tcu) -> None:
    uds = UdsServer(tcu)
    loop = Loop(bench_params, tcu)
    cmd = gear_command(tcu, "3")
    for _ in range(100):
        loop.cycle(cmd)
    unlock(uds, now=loop.t)
    assert uds.request(b"\x31\x01\x02\x01\x03\x04\x00\xfa", loop.t) == [b"\x7f\x31\x78"]
    assert uds.request(b"\x22\xf1\x90", loop.t) == [b"\x7f\x22\x22"]  # busy
    responses: list[bytes] = []
    for _ in range(3000):
        responses += loop.cycle(cmd, uds)
        if responses and responses[-1][0] == 0x71:
            break
    assert responses[:-1] == [b"\x7f\x31\x78"] * (len(responses) - 1)
    final = responses[-1]
    assert final[:4] == b"\x71\x01\x02\x01"
    status, sync_ms, tau_ms = struct.unpack(">BHH", final[4:])
    assert status == 0
    assert tau_ms == 250
    assert 300 < sync_ms < 700  # C2 grips after its fill time, then synchronises
    for _ in range(200):
        loop.cycle(cmd, uds)
    assert tcu.gear == "4"
    r = loop.out.w_in_rad_s / loop.out.w_out_rad_s
    assert abs(r - float(bench_params.train.gears["4"].ratio)) < 1e-3
    assert uds.request(b"\x31\x03\x02\x01", loop.t) == [b"\x71\x03\x02\x01" + final[4:]]


@pytest.mark.slow_uncompiled
def test_plateau_routine_measures_the_return_spring(bench_params: BenchParams, tcu: Tcu) -> None:
    uds = UdsServer(tcu)
    loop = Loop(bench_params, tcu, gear="3")
    cmd = gear_command(tcu, "3")
    for _ in range(50):
        loop.cycle(cmd)
    unlock(uds, now=loop.t)
    k27 = tcu.p.elements.index("K27")  # open in 3rd gear
    assert uds.request(b"\x31\x01\x02\x02" + bytes((k27,)), loop.t) == [b"\x7f\x31\x78"]
    responses: list[bytes] = []
    for _ in range(4000):
        responses += loop.cycle(cmd, uds)
        if responses and responses[-1][0] == 0x71:
            break
    assert b"\x7f\x31\x78" in responses[:-1]  # at least one repeat: the routine takes > 2 s
    status, apply_l, apply_s, rel_l, rel_s = struct.unpack(">BHhHh", responses[-1][4:])
    act = bench_params.elements[k27].actuator
    assert status == 0
    # apply plateau between its foot and top, rising; release plateau lower, falling
    assert (
        act.p_rs_apply_bar - act.dp_rs_apply_bar - 0.05 < apply_l / 1000 < act.p_rs_apply_bar + 0.05
    )
    assert apply_s > 0
    assert (
        act.p_rs_release_bar - act.dp_rs_release_bar - 0.05
        < rel_l / 1000
        < act.p_rs_release_bar + 0.05
    )
    assert rel_s < 0
    assert "K27" not in tcu.overrides  # control handed back
    assert uds.request(b"\x31\x03\x02\x02", loop.t)[0][:4] == b"\x71\x03\x02\x02"
    assert uds.request(b"\x31\x01\x02\x02\x09", loop.t) == [b"\x7f\x31\x31"]
    assert uds.request(b"\x31\x01\x02\x02", loop.t) == [b"\x7f\x31\x13"]


def _outputs(pressures: tuple[float, ...]) -> PlantOutputs:
    n = len(pressures)
    return PlantOutputs(0.0, (0.0,) * 8, 231.5, 100.0, 0.0, 0.0, pressures, ("S3",) * n,
                        (0.0,) * n, (0.0,) * n, 0.0, 0.0)  # fmt: skip


def test_a_pressure_fault_timer_runs_only_while_diagnosed(tcu: Tcu) -> None:
    """The timer of an element out of range survives command changes without a diagnosis
    (no plant values) in between, and restarts once a diagnosis saw it uncommanded."""
    third, fourth = gear_command(tcu, "3"), gear_command(tcu, "4")
    low = _outputs(tuple(0.0 if n == "K81" else 12.0 for n in tcu.p.elements))  # K81 stays low
    fault = tcu.p.fault_time_s
    tcu.step(0.0, third, low)  # K81 (3rd only) bad from t = 0
    tcu.step(0.1, fourth, None)  # K81 not commanded, but not diagnosed either
    tcu.step(0.2, third, None)
    tcu.step(fault, third, low)  # still the timer of t = 0: confirmed now
    assert tcu.dtcs.status[Dtc.PRESSURE_OUT_OF_RANGE] & TEST_FAILED
    tcu.dtcs.clear()
    tcu.step(fault + 0.1, fourth, low)  # diagnosed without K81: its timer is gone
    tcu.step(fault + 0.2, third, low)
    tcu.step(fault + 0.3, third, low)
    assert not tcu.dtcs.status[Dtc.PRESSURE_OUT_OF_RANGE] & TEST_FAILED


def test_a_command_of_the_wrong_length_is_refused_every_time(tcu: Tcu) -> None:
    short = TcuCommand((12.0, 12.0))
    for k in range(3):
        with pytest.raises(ValueError, match=r"2 pressure commands for 6 elements|zip"):
            tcu.step(0.001 * k, short if k == 0 else None, None)
