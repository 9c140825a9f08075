"""Table 2 and the tau study through the CLI, with the numbers the paper shows.

The paper's figures are those of its ideal bench (``configs/paper.toml``); the default bench
with every effect on is checked against the bounds its measured signals allow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import TYPE_CHECKING

import pytest

from bench_server.cli import main
from tests.helpers.configs import PAPER

if TYPE_CHECKING:
    from pathlib import Path

GEARS = ["1", "2", "3", "4", "5", "6", "7", "8", "9", "R"]


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def cli_json(*argv: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", *argv], capture_output=True, text=True, check=True
    )
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def ratios(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("ratios")
    return cli_json(
        "experiment", "ratios", "--config", str(PAPER), "--json", "--out", str(out)
    ), out


def test_ratios_keys(ratios: tuple[dict, Path]) -> None:
    res, out = ratios
    assert list(res["gears"]) == GEARS
    for g in res["gears"].values():
        assert {"design", "static_100", "static_500", "dynamic_max_abs_dev"} <= set(g)
    assert (out / "ratios_dynamic.png").is_file()


@pytest.mark.parametrize("gear", GEARS)
def test_static_ratio_equals_design_to_4_digits(ratios: tuple[dict, Path], gear: str) -> None:
    g = ratios[0]["gears"][gear]
    assert f"{g['static_100']:.4g}" == f"{g['design']:.4g}"
    if abs(g["design"]) * 500 <= 700:
        assert f"{g['static_500']:.4g}" == f"{g['design']:.4g}"
    else:
        assert g["static_500"] is None


@pytest.mark.parametrize("gear", GEARS)
def test_the_input_turns_forward_in_every_gear_the_output_backwards_in_reverse(
    ratios: tuple[dict, Path], gear: str
) -> None:
    g = ratios[0]["gears"][gear]
    assert g["input_speed_rad_s"] > 0.0  # as on a bench: the input machine turns forward
    assert g["output_speed_rad_s"] == (-100.0 if gear == "R" else 100.0)
    assert (g["static_100"] < 0.0) == (g["design"] < 0.0) == (gear == "R")  # the ratio's sign


@pytest.mark.parametrize("gear", GEARS)
def test_dynamic_ratio_deviation_within_limit(ratios: tuple[dict, Path], gear: str) -> None:
    dev = ratios[0]["gears"][gear]["dynamic_max_abs_dev"]
    assert 0.0 < dev <= 0.005  # the paper's model: up to 0.019 (reverse)


def test_design_ratios_are_table2(ratios: tuple[dict, Path]) -> None:
    table2 = [5.503, 3.333, 2.315, 1.661, 1.211, 1.000, 0.865, 0.717, 0.601, -4.932]
    got = [round(ratios[0]["gears"][g]["design"], 3) for g in GEARS]
    assert got == table2


@pytest.fixture(scope="module")
def shift(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("shift")
    taus = "150,200,250,300,350,400"
    argv = ("experiment", "overlap-shift", "--config", str(PAPER), "--tau", taus, "--json")
    return cli_json(*argv, "--out", str(out)), out


def test_shift_is_3_to_4_k81_off_k27_on(shift: tuple[dict, Path]) -> None:
    setup = shift[0]["setup"]
    assert (setup["off_going_c1"], setup["on_coming_c2"]) == ("K81", "K27")
    assert list(shift[0]["tau_ms"]) == ["150", "200", "250", "300", "350", "400"]
    assert (shift[1] / "overlap_shift.png").is_file()


@pytest.mark.parametrize("tau", ["150", "200", "250"])
def test_short_sleep_times_shift_cleanly(shift: tuple[dict, Path], tau: str) -> None:
    r = shift[0]["tau_ms"][tau]
    assert r["tie_up"] is False
    assert r["trigger"] == "C2_rising"
    assert r["tie_up_energy_j"] < 0.1 * shift[0]["tau_ms"]["300"]["tie_up_energy_j"]
    assert r["energy_c1_j"] < 10.0  # the off-going element is released before C2 grips
    assert r["sync_time_s"] is not None


@pytest.mark.parametrize("tau", ["300", "350", "400"])
def test_long_sleep_times_tie_up_and_trigger_changes(shift: tuple[dict, Path], tau: str) -> None:
    r = shift[0]["tau_ms"][tau]
    assert r["tie_up"] is True
    assert r["trigger"] == "C1_falling"


def test_strain_rises_with_tau_from_300(shift: tuple[dict, Path]) -> None:
    by = shift[0]["tau_ms"]
    energy = [by[t]["tie_up_energy_j"] for t in ("300", "350", "400")]
    assert energy == sorted(energy)
    assert energy[0] > 0.0
    c1 = [by[t]["energy_c1_j"] for t in ("250", "300", "350", "400")]
    assert c1 == sorted(c1)
    dips = [by[t]["min_t_out_nm"] for t in ("300", "350", "400")]
    assert dips == sorted(dips, reverse=True)
    syncs = [by[t]["sync_time_s"] for t in ("300", "350", "400")]
    assert syncs == sorted(syncs)  # synchronisation comes later the longer C1 holds


def test_not_a_single_swap_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "overlap-shift", "--from-gear", "1", "--to-gear", "6"]) == 2
    assert "not a single-swap shift" in capsys.readouterr().err


def test_bad_tau_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["experiment", "overlap-shift", "--tau", "abc"])
    assert info.value.code == 2


def test_bench_plant_json(capsys: pytest.CaptureFixture[str]) -> None:
    res = run_json(capsys, "bench", "plant", "--json", "--seconds", "0.5", "--batch", "2")
    assert {"real_time_factor", "substeps_per_s", "h_s"} <= set(res)
    assert res["h_s"] == 1e-4
    assert res["real_time_factor"] > 0.0
    assert res["batch"]["benches"] == 2
    assert res["batch"]["substeps_per_s"] > 0.0


@pytest.fixture(scope="module")
def real_ratios() -> dict:
    return cli_json("experiment", "ratios", "--json")


@pytest.mark.parametrize("gear", GEARS)
def test_the_real_bench_keeps_its_static_ratios_and_deviates_more_dynamically(
    real_ratios: dict, ratios: tuple[dict, Path], gear: str
) -> None:
    g, ideal = real_ratios["gears"][gear], ratios[0]["gears"][gear]
    for key in ("static_100", "static_500"):
        if g[key] is not None:
            assert abs(g[key] - g["design"]) <= 5e-5  # rigid gears: the shaft speeds stay exact
    # compliant shafts ring after the load reversal: more than the rigid bench
    assert g["dynamic_max_abs_dev"] > ideal["dynamic_max_abs_dev"]
