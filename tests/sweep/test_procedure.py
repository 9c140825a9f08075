"""The in-process overlap-shift procedure: the lockstep batch is the server's own cycle, a
variant's result does not depend on its batch, and the verdicts follow the physics."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import station_parts
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs
from bench_server.station import Station
from bench_server.sweep.batch import Shift, run_chunk
from bench_server.sweep.overlap import OverlapUpshift
from bench_server.sweep.shift_params import PARAMS

ROOT = Path(__file__).resolve().parents[2]


SENSORS_OFF = "[sensors]\nenabled = false\n"


@pytest.fixture(scope="module")
def bench() -> tuple[Any, Any]:
    # the TCU reads exact shaft speeds here: the kernel-alone references below do too (the
    # sweep with the speed sensors on: tests/sweep/test_tie_up.py)
    cfg = load_config(None, {"sensors.enabled": (False, "test")})
    return cfg, load_bench_params(cfg, None)


def single(cfg: Any, params: Any, values: dict[str, float], **kw: Any) -> dict[str, Any]:
    """One variant on one server stepped by its own ``cycle`` (as ``bench-server run``)."""
    s = Station(station_parts(cfg, params, FastBench(params)))
    p = OverlapUpshift.with_defaults(values, **{"key_mask": cfg.uds.key_mask, **kw})
    p.begin(s)
    k = 0
    while True:
        p.before_cycle(s)
        s.cycle(k)
        p.after_cycle(s)
        k += 1
        if p.done(s):
            row = p.result(s, 0)
            row["trace"] = p.trace
            return row


def test_lockstep_rows_equal_the_servers_own_cycle(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    v = {"tau_ms": 300.0, "duration_s": 2.0}
    want = single(cfg, params, v, keep_trace=True)
    (got,) = run_chunk(cfg, params, Shift(), [(0, v)], traces=frozenset({0}))
    assert got == want  # bit for bit, trace included
    assert len(got["trace"]) > 500


def test_a_variant_does_not_depend_on_its_batch(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    vs = [
        (0, {"tau_ms": 200.0}),
        (1, {"tau_ms": 350.0}),
        (2, {"tau_ms": 350.0, "input_torque_nm": 80.0}),
    ]
    together = run_chunk(cfg, params, Shift(), vs)
    alone = run_chunk(cfg, params, Shift(), [vs[1]])
    assert together[1] == {**alone[0], "variant": 1}
    assert together[1] != together[2]  # the torque changes the result
    assert [r["variant"] for r in together] == [0, 1, 2]


def kernel_sync_ms(params: Any, tau_ms: float, settle_s: float = 1.0) -> int:
    """The routine's sync time from the plant kernel alone, stepped with the same commands.

    No server, PLC or UDS: the [start] operating point (3rd gear at 12 bar, 100 rad/s out,
    50 N*m in) for ``settle_s``; then C2 at the routine's 6 bar, C1 released ``tau_ms``
    later, and the first cycle whose ratio is within 0.5 % of R_4 (as the routine sees the
    previous cycle's outputs, time from the C2 command in the cycle clock's own sums).
    """
    tr = params.train
    names, r4 = tr.element_names, float(tr.gears["4"].ratio)
    g3, g4 = set(tr.gears["3"].elements), set(tr.gears["4"].elements)
    ((c1,), (c2,)) = (g3 - g4, g4 - g3)
    valve = params.elements[0].actuator.valve  # current (x) -> pressure (y), the same for all
    ma = {b: float(np.interp(b, valve.y, valve.x)) for b in (0.0, 6.0, 12.0)}  # its inverse

    def inputs(bar: dict[str, float]) -> PlantInputs:
        return PlantInputs(tuple(ma[bar.get(n, 0.0)] for n in names), True, True, 50.0, 100.0)

    plant = FastBench(params)
    plant.reset("3", 100.0, 12.0)
    hold, t = dict.fromkeys(g3, 12.0), 0.0
    for _ in range(round(settle_s / params.cycle_s)):
        out = plant.step(inputs(hold))
        t += params.cycle_s
    t0, shift = t, {**hold, c2: 6.0}
    while t - t0 < 3.0:
        released = t - t0 >= tau_ms / 1000.0
        if released and abs(out.w_in_rad_s / out.w_out_rad_s - r4) <= 0.005 * r4:
            return round((t - t0) * 1000.0)
        out = plant.step(inputs({**shift, c1: 0.0} if released else shift))
        t += params.cycle_s
    raise AssertionError("the kernel did not synchronise")


def test_the_good_unit_passes_at_250_ms_like_the_smoke_plan(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    (r,) = run_chunk(cfg, params, Shift(), [(0, {})])
    assert r["error"] == ""
    assert r["verdict"] == "pass"
    assert r["status"] == 0
    assert r["shift_start_s"] == pytest.approx(1.0)  # at speed from the start, settle 1 s
    assert r["sync_time_ms"] == kernel_sync_ms(params, r["tau_ms"])  # to the cycle
    # the plant alone at the same operating point (the [start] state for the 1 s settle):
    # what the output shaft carries, losses and all
    plant = FastBench(params)
    plant.reset("3", 100.0, 12.0)
    valve = params.elements[0].actuator.valve
    ma = float(np.interp(12.0, valve.y, valve.x))
    on = set(params.train.gears["3"].elements)
    u = PlantInputs(tuple(ma if n in on else 0.0 for n in params.train.element_names),
                    True, True, 50.0, 100.0)  # fmt: skip
    for _ in range(1000):
        steady = plant.step(u).t_out_nm
    assert r["torque_before_nm"] == pytest.approx(steady, rel=1e-3)
    assert r["torque_before_nm"] < 50.0 * float(params.train.gears["3"].ratio)  # losses
    assert r["plc_mode"] == 3  # still running


def test_a_long_sleep_ties_up_and_a_very_long_one_fails(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    rows = run_chunk(
        cfg, params, Shift(), [(i, {"tau_ms": t}) for i, t in enumerate((250.0, 400.0, 900.0))]
    )
    e1 = [r["energy_c1_j"] for r in rows]
    assert e1[0] < 5.0 < e1[1]  # C1 slips under load only when both elements hold (tie-up)
    assert rows[1]["torque_dip_nm"] > rows[0]["torque_dip_nm"]
    late = rows[2]
    assert late["sync_time_ms"] > 900.0  # C2 cannot synchronise before C1 lets go
    assert late["pass_sync_time"] is False
    assert late["verdict"] == "fail"


def test_a_wrong_security_key_is_an_error_not_a_verdict(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    r = single(cfg, params, {"duration_s": 1.5}, key_mask=cfg.uds.key_mask ^ 1)
    assert r["error"] == "NRC 0x35 to service 0x27"  # invalidKey
    assert r["status"] is None
    assert r["verdict"] == "fail"


def test_timeouts_name_the_step_that_did_not_finish(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    rows = run_chunk(
        cfg, params, Shift(),
        [(0, {"timeout_s": 1.2}), (1, {"settle_s": 2.0, "timeout_s": 1.5}),
         (2, {"hold_bar": 0.0, "duration_s": 1.5})],
    )  # fmt: skip
    routine, settle, dry = rows
    assert routine["error"] == "timed out in the routine (timeout_s 1.2)"
    assert routine["simulated_s"] == pytest.approx(1.2)
    assert settle["error"] == "timed out while settling (timeout_s 1.5)"
    assert settle["torque_dip_nm"] is None
    assert dry["error"] == "NRC 0x22 to service 0x31"  # conditionsNotCorrect: not in gear 3
    assert all(r["verdict"] == "fail" for r in rows)


def test_the_shift_waits_for_the_speed_and_a_plc_trip_fails(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    # the interlock at the input drive's own limit (the default sits 20 rad/s above it)
    cfg = cfg.model_copy(
        update={"plc": cfg.plc.model_copy(update={"max_input_speed_rad_s": 700.0})}
    )
    base, fast, trip, short = run_chunk(
        cfg, params, Shift(),
        [(0, {}), (1, {"output_speed_rad_s": 200.0}), (2, {"output_speed_rad_s": 300.0}),
         (3, {"duration_s": 1.5})],
    )  # fmt: skip
    assert base["shift_start_s"] == pytest.approx(1.0)  # at speed from the start
    # at speed = within 2 rad/s of 200, ramping from 100 at 200 rad/s^2: 0.49 s, then settle 1 s
    assert fast["shift_start_s"] > 1.0 + (100.0 - 2.0) / 200.0
    assert fast["verdict"] == "pass"
    # duration_s is a minimum: settle 1 s + routine ~0.53 s + 0.5 s after the shift
    assert short["simulated_s"] > 2.0
    assert short["verdict"] == "pass"
    # 300 rad/s out in 3rd: ~694 rad/s in, and the shift's flare passes the 700 rad/s limit
    assert trip["fault_code"] == 2  # OVERSPEED_IN
    assert trip["pass_plc_running"] is False
    assert trip["verdict"] == "fail"


def test_the_tester_beats_the_heartbeat_and_enables_the_drives(tmp_path: Path) -> None:
    cfg_file = tmp_path / "strict.toml"
    cfg_file.write_text('[plc]\nheartbeat_arm = "always"\n[start]\ndrives_enabled = false\n')
    cfg = load_config(str(cfg_file))
    (r,) = run_chunk(cfg, load_bench_params(cfg, str(cfg_file)), Shift(), [(0, {})])
    assert r["fault_code"] == 0  # no HEARTBEAT fault: the watchdog saw the beats
    assert r["torque_before_nm"] > 80.0  # the drives run: 50 N*m in 3rd, less the losses
    assert r["verdict"] == "pass"


def test_a_uut_defect_of_the_config_is_swept_too(bench: tuple[Any, Any], tmp_path: Path) -> None:
    cfg_file = tmp_path / "slow.toml"
    cfg_file.write_text(
        SENSORS_OFF + '[uut]\ndefects = [{ kind = "slow_fill", element = "K27" }]\n'
    )
    cfg = load_config(str(cfg_file))
    (bad,) = run_chunk(cfg, load_bench_params(cfg, str(cfg_file)), Shift(), [(0, {})])
    (good,) = run_chunk(*bench, Shift(), [(0, {})])
    params = bench[1]
    k = params.train.element_names.index("K27")
    gap = params.elements[k].actuator.t_gap_s
    slow = tuple(  # the defect by hand: K27's gap takes twice as long to fill
        replace(e, actuator=replace(e.actuator, t_gap_s=2.0 * gap)) if i == k else e
        for i, e in enumerate(params.elements)
    )
    assert bad["sync_time_ms"] == kernel_sync_ms(replace(params, elements=slow), bad["tau_ms"])
    assert bad["sync_time_ms"] > good["sync_time_ms"] + 1000.0 * gap  # one more t_gap at least
    assert bad["verdict"] == "fail"


def test_defaults_are_the_smoke_plans() -> None:
    plan = tomllib.loads((ROOT / "automation" / "plans" / "smoke.toml").read_text())
    ou, init = plan["overlap_upshift"], plan["init"]
    d = {k: v[0] for k, v in PARAMS.items()}
    assert (d["tau_ms"], d["input_torque_nm"], d["output_speed_rad_s"], d["hold_bar"]) == (
        ou["tau_ms"], init["input_torque_nm"], init["output_speed_rad_s"], init["hold_bar"],
    )  # fmt: skip
    assert [d["sync_time_min_ms"], d["sync_time_max_ms"]] == ou["sync_time_ms"]
    assert d["max_torque_dip_nm"] == ou["max_torque_dip_nm"]
    assert d["max_torque_peak_nm"] == ou["max_torque_peak_nm"]
    assert d["max_tie_up_ms"] == ou["max_tie_up_ms"]
    assert d["tie_up_contact_bar"] == ou["tie_up_contact_bar"]
    assert (ou["from_gear"], ou["to_gear"]) == (Shift().from_gear, Shift().to_gear)


def test_a_defect_factor_is_a_sweep_parameter(bench: tuple[Any, Any], tmp_path: Path) -> None:
    from bench_server.sweep.run import Plan, run_sweep

    cfg, params = bench
    vs = [{"slow_fill.K27": f, "tau_ms": 250.0} for f in (1.0, 2.0)]
    vs += [{"slow_fill.K27": 2.0, "tau_ms": 400.0}]
    rows, info = run_sweep(cfg, params, Shift(), vs, Plan(workers=1))
    assert info["chunks"] == 2  # one plant per chunk: grouped by the defect factors
    good, slow, slow400 = rows
    assert [r["variant"] for r in rows] == [0, 1, 2]
    assert slow400["slow_fill.K27"] == 2.0
    (ref_good,) = run_chunk(cfg, params, Shift(), [(0, {})])
    assert {**good, "slow_fill.K27": None} == {**ref_good, "slow_fill.K27": None}  # 1.0 = good
    cfg_file = tmp_path / "slow.toml"
    cfg_file.write_text(
        SENSORS_OFF + '[uut]\ndefects = [{ kind = "slow_fill", element = "K27" }]\n'
    )
    cfg2 = load_config(str(cfg_file))
    (ref_slow,) = run_chunk(cfg2, load_bench_params(cfg2, str(cfg_file)), Shift(), [(1, {})])
    assert {**slow, "slow_fill.K27": None} == {**ref_slow, "slow_fill.K27": None}  # 2.0 = default
    assert slow["verdict"] == "fail"


def test_a_chunk_has_one_plant(bench: tuple[Any, Any]) -> None:
    with pytest.raises(ValueError, match="same defect factors"):
        run_chunk(*bench, Shift(), [(0, {"weak_clutch.K81": 0.7}), (1, {})])
