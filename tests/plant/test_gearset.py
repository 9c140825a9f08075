"""Gear train: ratios and torque shares computed from the 9G-TRONIC structure."""

from __future__ import annotations

import tomllib
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from bench_server.config.plant import DEFAULT_TRANSMISSION, load_transmission
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

ROOT = Path(__file__).resolve().parents[2]
TABLE2 = {
    "1": 5.503, "2": 3.333, "3": 2.315, "4": 1.661, "5": 1.211,
    "6": 1.000, "7": 0.865, "8": 0.717, "9": 0.601, "R": -4.932,
}  # fmt: skip
EXACT = {
    "1": Fraction(6835, 1242), "2": Fraction(10, 3), "3": Fraction(125, 54),
    "4": Fraction(299, 180), "5": Fraction(1075, 888), "6": Fraction(1),
    "7": Fraction(58781, 67944), "8": Fraction(43, 60), "9": Fraction(52675, 87576),
    "R": Fraction(-6125, 1242),
}  # fmt: skip
SHARES = {  # docs/configuration.md, |element torque| per unit input torque
    "1": {"B05": 0.651, "B06": 3.852, "K38": 3.130},
    "2": {"B06": 2.333, "K81": 1.000, "K38": 1.000},
    "3": {"B05": 0.306, "B06": 1.620, "K81": 1.469},
    "4": {"B05": 0.0, "B06": 0.661, "K27": 0.717},
    "5": {"B05": 0.211, "K81": 1.013, "K27": 1.211},
    "6": {"K81": 0.395, "K38": 0.395, "K27": 1.000},
    "7": {"B05": 0.135, "K38": 0.649, "K27": 0.865},
    "8": {"B08": 0.283, "K38": 0.283, "K27": 0.717},
    "9": {"B08": 0.503, "B05": 0.105, "K27": 0.601},
    "R": {"B08": 3.130, "B05": 0.651, "B06": 3.452},
}


def test_shipped_transmission_file_equals_the_built_in_one() -> None:
    assert (ROOT / "configs" / "at_9speed.toml").read_bytes() == DEFAULT_TRANSMISSION.read_bytes()


def test_free_train_has_four_degrees_of_freedom(bench_params: BenchParams) -> None:
    tr = bench_params.train
    assert tr.dof == 4
    assert tr.shaft_names[tr.coordinates[0]] == "IN"
    assert tr.shaft_names[tr.coordinates[1]] == "OUT"


@pytest.mark.parametrize("gear", list(TABLE2))
def test_ratio_matches_table2_and_exact_fraction(bench_params: BenchParams, gear: str) -> None:
    ratio = bench_params.train.gears[gear].ratio
    assert ratio == EXACT[gear]
    assert round(float(ratio), 3) == pytest.approx(TABLE2[gear], abs=1e-9)


@pytest.mark.parametrize("gear", list(SHARES))
def test_torque_shares_match_domain(bench_params: BenchParams, gear: str) -> None:
    shares = bench_params.train.gears[gear].torque_shares
    assert set(shares) == set(SHARES[gear])
    for element, share in SHARES[gear].items():
        assert abs(shares[element]) == pytest.approx(share, abs=6e-4)


def _with_gears(tmp_path: Path, gears: dict[str, list[str]]) -> Path:
    data = tomllib.loads(DEFAULT_TRANSMISSION.read_text())
    text = DEFAULT_TRANSMISSION.read_text()
    start = text.index("[gearset.gears]")
    end = text.index("\n[", start + 1)
    body = "\n".join(f'"{g}" = [{", ".join(repr(e) for e in els)}]' for g, els in gears.items())
    path = tmp_path / "at.toml"
    path.write_text(text[:start] + "[gearset.gears]\n" + body.replace("'", '"') + "\n" + text[end:])
    assert tomllib.loads(path.read_text())["gearset"]["sets"] == data["gearset"]["sets"]
    return path


@pytest.mark.parametrize(
    ("elements", "reason"),
    [
        (["B08", "K81", "B05"], "brakes the input"),
        (["B08", "B06", "K38"], "holds the output"),
        (["B05", "B06"], "under-determined"),
        (["B05", "B06", "K38", "K81"], "over-determined"),
        (["B05", "B06", "B07"], "unknown element"),
    ],
)
def test_ill_posed_gear_is_refused(tmp_path: Path, elements: list[str], reason: str) -> None:
    path = _with_gears(tmp_path, {"1": ["B05", "B06", "K38"], "X": elements})
    with pytest.raises(ConfigError) as info:
        load_transmission(path, 1e-4)
    assert info.value.field == "gearset.gears.X"
    assert reason in info.value.reason
    assert "gear X" in info.value.reason
    if reason != "unknown element":
        assert " + ".join(elements) in info.value.reason


def test_missing_element_physics_is_refused(tmp_path: Path) -> None:
    text = DEFAULT_TRANSMISSION.read_text()
    start = text.index("[shift_elements.K27]")
    end = text.index("\n[", start + 1)
    path = tmp_path / "at.toml"
    path.write_text(text[:start] + text[end + 1 :])
    with pytest.raises(ConfigError) as info:
        load_transmission(path, 1e-4)
    assert info.value.field == "shift_elements.K27"


def test_oscillating_friction_loop_is_refused(tmp_path: Path) -> None:
    text = DEFAULT_TRANSMISSION.read_text().replace("ti_s = 2e-3", "ti_s = 5e-4")
    path = tmp_path / "at.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_transmission(path, 1e-4)
    assert info.value.field == "friction.ti_s"
    assert "0.000666667" in info.value.reason
