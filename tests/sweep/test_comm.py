"""Communication factors: what the station receives is what the factor says, seeded, and the
procedure's verdicts tell a communication fault (error) from a unit's (fail) where it can."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import pytest

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix, station_parts
from bench_server.faults.models import Delay, rng
from bench_server.plant.kernel import FastBench
from bench_server.station import Station
from bench_server.sweep import options
from bench_server.sweep.batch import Shift, run_chunk
from bench_server.sweep.comm import Link, can_loss_model
from bench_server.sweep.options import OptionError
from bench_server.sweep.overlap import OverlapUpshift
from bench_server.sweep.overlap_timed import TIMED_OUT, OverlapUpshiftTimed
from bench_server.sweep.report import read_csv
from bench_server.sweep.shift_params import COMM_COLUMNS

if TYPE_CHECKING:
    from pathlib import Path

SHORT = {"settle_s": 0.3, "duration_s": 1.6}


@pytest.fixture(scope="module")
def bench() -> tuple[Any, Any]:
    cfg = load_config(None)
    return cfg, load_bench_params(cfg, None)


def stepped(
    cfg: Any, params: Any, given: dict[str, float], timed: bool = True
) -> tuple[dict[str, Any], Any, Station, list[float]]:
    """One variant on its own station; the row, the procedure, the station, and per cycle the
    TCU's command of the off-going element K81 (what the station took from the frames)."""
    parts = station_parts(cfg, params, FastBench(params))
    if timed:
        parts = replace(parts, matrix=build_matrix(cfg, params, None))
    s = Station(parts)
    kind = OverlapUpshiftTimed if timed else OverlapUpshift
    p = kind.with_defaults({**SHORT, **given}, key_mask=cfg.uds.key_mask)
    p.begin(s)
    k81 = params.train.element_names.index("K81")
    seen = []
    k = 0
    while not p.done(s):
        p.before_cycle(s)
        s.cycle(k)
        p.after_cycle(s)
        cmd = s.tcu.command
        seen.append(cmd.pressure_bar[k81] if cmd is not None else float("nan"))
        k += 1
    return p.result(s, 0), p, s, seen


def first_zero(seen: list[float]) -> int:
    return next(i for i, v in enumerate(seen) if v == 0.0)


def test_a_link_delays_exactly_keeps_order_and_never_goes_negative() -> None:
    fixed = Link(Delay(5.0), rng(1, 0))
    assert fixed.send(1_000_000, "a") == 6_000_000
    assert fixed.due(5_999_999) == []
    assert fixed.due(6_000_000) == ["a"]
    jitter = Link(Delay(0.0, "uniform", 20.0), rng(1, 0))
    arrivals = [jitter.send(i * 10_000_000, i) for i in range(200)]
    assert all(a is not None and a >= 0 for a in arrivals)
    assert arrivals == sorted(arrivals)  # never before an earlier message of the stream
    assert jitter.due(10**12) == list(range(200))
    assert len(set(arrivals)) > 150  # it does jitter


def test_can_loss_bursts_have_the_asked_rate_and_length() -> None:
    loss, g = can_loss_model(0.2, 5.0), rng(3, 11)
    lost = [loss.lost(g) for _ in range(100_000)]
    assert loss.rate == pytest.approx(0.2)
    assert sum(lost) / len(lost) == pytest.approx(0.2, abs=0.01)
    bursts, run = [], 0
    for x in [*lost, False]:
        if x:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    assert sum(bursts) / len(bursts) == pytest.approx(5.0, rel=0.05)


def test_the_timed_procedure_on_a_perfect_link_has_the_routines_verdicts(
    bench: tuple[Any, Any],
) -> None:
    cfg, params = bench
    vs = [(0, {"tau_ms": 250.0}), (1, {"tau_ms": 300.0})]
    routine = run_chunk(cfg, params, Shift(), vs)
    timed = run_chunk(cfg, params, Shift(procedure="timed"), vs)
    assert [r["verdict"] for r in routine] == [r["verdict"] for r in timed] == ["pass", "fail"]
    assert timed[1]["failed"] == routine[1]["failed"] == "tie_up"
    assert [r["tau_realised_ms"] for r in timed] == [250.0, 300.0]
    assert timed[0]["procedure"] == "timed"
    assert "procedure" not in routine[0]  # no factor, the routine: the columns of before


def test_a_command_delay_of_5_ms_makes_the_release_arrive_5_cycles_later(
    bench: tuple[Any, Any],
) -> None:
    cfg, params = bench
    base, p0, _, seen0 = stepped(cfg, params, {})
    late, p5, _, seen5 = stepped(cfg, params, {"cmd_delay_ms": 5.0})
    assert p5.t_shift_s == p0.t_shift_s  # the procedure releases at the same time
    assert first_zero(seen5) == first_zero(seen0) + 5
    assert late["tau_realised_ms"] == base["tau_realised_ms"] == 250.0
    assert late["cmd_delay_ms"] == 5.0
    assert late["verdict"] == base["verdict"] == "pass"


def test_an_answer_delay_is_seen_in_the_procedures_sync_time(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    base, *_ = stepped(cfg, params, {})
    late, *_ = stepped(cfg, params, {"answer_delay_ms": 7.0})
    assert late["sync_time_ms"] == base["sync_time_ms"] + 7.0
    assert late["tau_realised_ms"] == 250.0


def test_the_jitter_of_a_seed_is_the_same_and_another_seed_differs(
    bench: tuple[Any, Any],
) -> None:
    cfg, params = bench
    j = {"cmd_jitter_ms": 15.0, **SHORT}
    rows = run_chunk(
        cfg, params, Shift(procedure="timed"),
        [(0, {**j, "seed": 1.0}), (1, {**j, "seed": 1.0}), (2, {**j, "seed": 2.0})],
    )  # fmt: skip
    again = run_chunk(cfg, params, Shift(procedure="timed"), [(0, {**j, "seed": 1.0})])
    assert rows[0] == again[0]
    assert rows[1] == {**rows[0], "variant": 1}
    assert rows[0]["tau_realised_ms"] != 250.0  # jittered
    assert rows[2]["tau_realised_ms"] != rows[0]["tau_realised_ms"]
    # the arrival times themselves
    _, p1, s1, _ = stepped(cfg, params, {"cmd_jitter_ms": 15.0, "seed": 1.0})
    _, q1, _, _ = stepped(cfg, params, {"cmd_jitter_ms": 15.0, "seed": 1.0})
    _, p2, _, _ = stepped(cfg, params, {"cmd_jitter_ms": 15.0, "seed": 2.0})
    assert p1._arrived == q1._arrived
    assert p1._arrived != p2._arrived
    # never reordered: the station's alive-counter check saw every frame in order, none lost
    c = s1.matrix.counters if s1.matrix is not None else None
    assert c is not None
    assert (c.stale_counter, c.wrong_sequence, c.counter_jumps) == (0, 0, 0)
    in_flight = sum(len(link.queue) for link in p1.comm.can.values())
    assert c.rx_ok == 2 * p1._counter - in_flight


def test_all_can_frames_lost_leave_the_tcu_on_its_start_command(bench: tuple[Any, Any]) -> None:
    # the TCU's documented reaction to no frame ever: no automation, no timeout; it keeps the
    # [start] command (3rd gear), so the procedure sees no shift: a wrong fail, not an error
    cfg, params = bench
    row, p, s, seen = stepped(cfg, params, {"can_loss": 1.0})
    assert s.matrix is not None
    assert s.matrix.counters.rx_ok == 0
    assert s.tcu.last_valid_s is None
    assert s.tcu.timed_out is False
    assert set(seen) == {cfg.start.hold_pressure_bar}  # K81 never released
    assert row["can_frames_lost"] == 2 * p._counter  # two messages per period, all lost
    assert (row["status"], row["verdict"], row["error"]) == (1, "fail", "")
    assert row["failed"] == "synchronised sync_time"
    assert row["tau_realised_ms"] is None


def test_a_burst_of_lost_frames_times_the_tcu_out_and_is_an_error(
    bench: tuple[Any, Any],
) -> None:
    cfg, params = bench
    row, _, s, _ = stepped(cfg, params, {"can_loss": 0.5, "can_loss_burst": 20.0, "seed": 1.0})
    assert s.tcu.dtcs.matching(0xFF)  # COMMAND_TIMEOUT stored
    assert (row["verdict"], row["error"]) == ("error", TIMED_OUT)


def test_all_uds_lost_is_an_error_after_the_retries_not_a_fail(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    row, *_ = stepped(cfg, params, {"uds_loss": 1.0}, timed=False)
    assert row["error"] == "no answer to 10 in 3 attempts (P2 0.2 s)"
    assert row["verdict"] == "error"
    assert row["uds_lost"] == 3
    assert row["status"] is None


def test_the_routine_keeps_its_tau_whatever_the_link(bench: tuple[Any, Any]) -> None:
    cfg, params = bench
    row, *_ = stepped(
        cfg, params, {"cmd_delay_ms": 20.0, "cmd_jitter_ms": 10.0, "seed": 3.0}, timed=False
    )
    assert (row["verdict"], row["tau_realised_ms"], row["error"]) == ("pass", 250.0, "")


@pytest.mark.parametrize(
    ("spec", "procedure", "message"),
    [
        ("cmd_delay_ms=-5", "timed", "--param: 'cmd_delay_ms=-5': -5 outside [0, 10000]"),
        ("can_loss=0,1.5", "timed", "--param: 'can_loss=0,1.5': 1.5 outside [0, 1]"),
        ("uds_loss=2", "routine", "--param: 'uds_loss=2': 2 outside [0, 1]"),
        ("seed=1.5", "timed", "--param: seed must be whole numbers (a generator's seed), got 1.5"),
        ("can_loss=0.1", "routine", "--param: can_loss: the routine procedure sends no CAN "
         "command frames (use --procedure timed)"),
        ("uds_loss=0.1", "timed", "--param: uds_loss: the timed procedure sends no UDS request "
         "(use --procedure routine)"),
        ("can_loss_burst=0.5", "timed", "--param: can_loss_burst is a mean burst length in "
         "frames (>= 1, 0 = none), got 0.5"),
    ],
)  # fmt: skip
def test_bad_factors_are_refused_naming_the_parameter(
    bench: tuple[Any, Any], spec: str, procedure: str, message: str
) -> None:
    _, params = bench
    with pytest.raises(OptionError) as err:
        options.variants([spec], params, procedure)
    assert str(err.value) == message


def test_a_burst_length_the_loss_rate_cannot_have_is_refused(bench: tuple[Any, Any]) -> None:
    _, params = bench
    with pytest.raises(OptionError, match=r"can_loss 0\.8 cannot have bursts of mean length 2"):
        options.variants(["can_loss=0.8", "can_loss_burst=2"], params, "timed")
    _, grid = options.variants(["can_loss=0.5", "can_loss_burst=2", "seed=1:3:1"], params, "timed")
    assert len(grid) == 3


def sweep(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bench_server", "sweep", *args],
        capture_output=True, text=True, timeout=240.0,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--param", "cmd_delay_ms=-1"], "--param: 'cmd_delay_ms=-1': -1 outside [0, 10000]"),
        (["--procedure", "timed", "--param", "can_loss=0:1.2:0.4"],
         "--param: 'can_loss=0:1.2:0.4': 1.2 outside [0, 1]"),
        (["--param", "can_loss=0.1"], "--param: can_loss: the routine procedure sends no CAN"),
    ],
)  # fmt: skip
def test_the_cli_refuses_bad_factors_with_exit_2(
    tmp_path: Path, args: list[str], message: str
) -> None:
    p = sweep(*args, "--out", str(tmp_path))
    assert p.returncode == 2
    assert p.stderr.startswith(f"bench-server: command line: {message}")
    assert not (tmp_path / "results.csv").exists()


def test_the_cli_runs_the_timed_procedure_with_factors(tmp_path: Path) -> None:
    p = sweep("--procedure", "timed", "--param", "tau=250", "--param", "cmd_jitter_ms=0,10",
              "--param", "seed=1:2:1", "--out", str(tmp_path), "--workers", "1",
              "--no-figures", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    rows = read_csv(tmp_path / "results.csv")
    with (tmp_path / "results.csv").open() as f:
        header = f.readline().strip().split(",")
    assert header[:13] == ["variant", *COMM_COLUMNS]
    assert [(r["cmd_jitter_ms"], r["seed"]) for r in rows] == [
        ("0.0", "1.0"), ("0.0", "2.0"), ("10.0", "1.0"), ("10.0", "2.0"),
    ]  # fmt: skip
    assert [r["tau_realised_ms"] for r in rows[:2]] == ["250.0", "250.0"]
    assert rows[2]["tau_realised_ms"] != rows[3]["tau_realised_ms"]  # seeds differ
    assert all(r["procedure"] == "timed" for r in rows)
    summary = json.loads(p.stdout)
    assert summary["procedure"] == "overlap-shift-timed"
    assert sum(summary["verdicts"].values()) == 4
