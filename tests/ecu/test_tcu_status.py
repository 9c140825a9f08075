"""TCU status values (the ``[can.matrix] tx`` names) and the manual command, sans-I/O.

The expected values follow from the TCU's inputs and the DBC's conventions (README "The TCU
over CAN"): speeds in rpm = rad/s * 60 / 2 pi, Gear 1-9, 10 = R, 15 = unknown, the actuator
state S1-S4 as 1-4, the UDS session byte, and the count of *confirmed* DTCs (status bit 0x08).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import pytest

from bench_server.ecu.dtc import Dtc
from bench_server.ecu.tcu import TcuCommand
from bench_server.plant.ports import PlantOutputs

if TYPE_CHECKING:
    from bench_server.ecu.tcu import Tcu
    from bench_server.plant.bench import BenchParams

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
TX_NAMES = {"w_in_rpm", "w_out_rpm", "w_int_rpm", "gear", "pump", "command_timeout", "eol_mode",
            "session", "dtc_count", "park_state", "park_engaged", "park_ratchets"}  # fmt: skip


def outputs(
    tcu: Tcu,
    w_in: float,
    w_out: float,
    pressures: tuple[float, ...] | None = None,
    states: tuple[str, ...] | None = None,
) -> PlantOutputs:
    n = len(tcu.p.elements)
    shafts = tuple(10.0 * (k + 1) + 0.25 for k in range(8))  # every shaft a different speed
    return PlantOutputs(0.0, shafts, w_in, w_out, 0.0, 0.0,
                        pressures if pressures is not None else (0.0,) * n,
                        states if states is not None else ("S1",) * n,
                        (0.0,) * n, (0.0,) * n, 0.0, 0.0)  # fmt: skip


def gear_cmd(tcu: Tcu, gear: str, bar: float = 12.0, **kw: object) -> TcuCommand:
    els = tcu.p.gears[gear]
    return TcuCommand(tuple(bar if n in els else 0.0 for n in tcu.p.elements), **kw)  # type: ignore[arg-type]


def w3(bench_params: BenchParams) -> int:
    return bench_params.train.shaft_names.index("W3")  # [tcu] intermediate_shaft


def test_status_before_any_command_or_plant_value(tcu: Tcu, bench_params: BenchParams) -> None:
    """Nothing received yet: speeds and pressures zero, gear unknown (15), pump on (the
    TCU's default), no timeout, EOL mode 0, every actuator in S1 (released)."""
    expected = dict.fromkeys(TX_NAMES, 0.0)
    expected.update(gear=15.0, pump=1.0, session=1.0)
    for name in tcu.p.elements:
        expected[f"pressure_bar.{name}"] = 0.0
        expected[f"state.{name}"] = 1.0
    assert tcu.status(w3(bench_params), 0x01) == expected


def test_status_in_third_gear_follows_the_plant_and_the_command(
    tcu: Tcu, bench_params: BenchParams
) -> None:
    w_out = 100.0
    w_in = w_out * tcu.p.ratios["3"]  # the design ratio: the TCU recognises 3rd gear
    pressures = tuple(1.25 + k for k in range(len(tcu.p.elements)))
    states = ("S1", "S2", "S3", "S4", "S3", "S2")
    state_codes = (1.0, 2.0, 3.0, 4.0, 3.0, 2.0)  # DBC: 1-4 = S1-S4
    tcu.step(0.0, gear_cmd(tcu, "3", pump_enable=False, eol_mode=2), None)
    tcu.step(0.001, None, outputs(tcu, w_in, w_out, pressures, states))
    assert tcu.gear == "3"
    status = tcu.status(w3(bench_params), 0x40)
    shaft = 10.0 * (w3(bench_params) + 1) + 0.25
    expected: dict[str, float] = {
        "w_in_rpm": w_in * RPM_PER_RAD_S,
        "w_out_rpm": w_out * RPM_PER_RAD_S,
        "w_int_rpm": shaft * RPM_PER_RAD_S,
        "gear": 3.0,
        "pump": 0.0,
        "command_timeout": 0.0,
        "eol_mode": 2.0,
        "session": 64.0,
        "dtc_count": 0.0,
        "park_state": 0.0,  # the park lock's defaults: out, not engaged, no ratchet
        "park_engaged": 0.0,
        "park_ratchets": 0.0,
    }
    for k, name in enumerate(tcu.p.elements):
        expected[f"pressure_bar.{name}"] = pressures[k]
        expected[f"state.{name}"] = state_codes[k]
    assert status == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert status.keys() == expected.keys()


def test_status_gear_codes_reverse_and_unknown(tcu: Tcu, bench_params: BenchParams) -> None:
    w_out = -50.0
    tcu.step(0.0, gear_cmd(tcu, "R"), outputs(tcu, w_out * tcu.p.ratios["R"], w_out))
    assert tcu.gear == "R"
    assert tcu.status(w3(bench_params), 1)["gear"] == 10.0  # DBC: 10 = R
    off = 1.1 * tcu.p.ratios["R"]  # ratio 10 % off: no gear recognised
    tcu.step(0.001, None, outputs(tcu, w_out * off, w_out))
    assert tcu.status(w3(bench_params), 1)["gear"] == 15.0  # DBC: 15 = unknown


def test_status_reports_the_timeout_and_counts_confirmed_dtcs(
    tcu: Tcu, bench_params: BenchParams
) -> None:
    tcu.step(0.0, gear_cmd(tcu, "3"), None)
    tcu.step(tcu.p.command_timeout_s + 0.001, None, None)
    status = tcu.status(w3(bench_params), 3)
    assert status["command_timeout"] == 1.0
    assert status["dtc_count"] == 1.0  # COMMAND_TIMEOUT confirmed
    assert status["session"] == 3.0
    tcu.dtcs.report(Dtc.RATIO_IMPLAUSIBLE, True)
    assert tcu.status(w3(bench_params), 3)["dtc_count"] == 2.0
    tcu.dtcs.status[Dtc.PRESSURE_OUT_OF_RANGE] = 0x01 | 0x02 | 0x04  # failed, pending only
    assert tcu.status(w3(bench_params), 3)["dtc_count"] == 2.0  # not confirmed: not counted
    tcu.dtcs.clear()
    assert tcu.status(w3(bench_params), 3)["dtc_count"] == 0.0


def test_manual_command_has_no_timeout_until_can_commands_arrive(
    tcu: Tcu, bench_params: BenchParams
) -> None:
    can = gear_cmd(tcu, "3")
    tcu.step(0.0, can, None)
    tcu.step(1.0, None, None)
    assert tcu.timed_out
    manual = gear_cmd(tcu, "4", bar=9.0, pump_enable=False)
    tcu.manual(manual)
    assert not tcu.timed_out  # at once, before the next cycle
    assert tcu.status(w3(bench_params), 1)["command_timeout"] == 0.0
    assert tcu.commanded_bar() == manual.pressure_bar
    for t in (2.0, 10.0, 100.0):  # no CAN command: the manual one holds
        valves, pump = tcu.step(t, None, None)
        assert not tcu.timed_out
        assert valves == tuple(tcu.current_ma(v) for v in manual.pressure_bar)
        assert pump is False
    tcu.step(100.5, can, None)  # CAN takes over again, with its timeout
    tcu.step(100.5 + tcu.p.command_timeout_s + 0.001, None, None)
    assert tcu.timed_out
