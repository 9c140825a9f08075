"""Parameter grids: ranges include their end, products vary the first name slowest, bad
options are refused with the option and the reason."""

from __future__ import annotations

import pytest

from bench_server.sweep.grid import GridError, parse_grid, parse_values
from bench_server.sweep.shift_params import ALIASES, PARAMS

LIMITS = {k: (lo, hi) for k, (_d, lo, hi) in PARAMS.items()}


def test_a_range_includes_its_end_without_drift() -> None:
    vals = parse_values("150:400:10", "tau")
    assert len(vals) == 26
    assert vals[0] == 150.0
    assert vals[-1] == 400.0
    assert vals[13] == 280.0
    assert parse_values("0:1:0.1", "x")[-1] == 1.0  # 10 * 0.1 is 1.0 here, not 0.9999999
    assert parse_values("0:1:0.3", "x") == (0.0, 0.3, 0.6, 0.9)  # stop not on the grid


def test_lists_and_single_values() -> None:
    assert parse_values("200,250, 300", "tau") == (200.0, 250.0, 300.0)
    assert parse_values("250", "tau") == (250.0,)


def test_a_grid_is_the_product_first_name_slowest() -> None:
    names, variants = parse_grid(["tau=150:250:50", "input_torque=30,50"], LIMITS, ALIASES)
    assert names == ("tau_ms", "input_torque_nm")
    assert variants == [
        {"tau_ms": 150.0, "input_torque_nm": 30.0},
        {"tau_ms": 150.0, "input_torque_nm": 50.0},
        {"tau_ms": 200.0, "input_torque_nm": 30.0},
        {"tau_ms": 200.0, "input_torque_nm": 50.0},
        {"tau_ms": 250.0, "input_torque_nm": 30.0},
        {"tau_ms": 250.0, "input_torque_nm": 50.0},
    ]


def test_no_param_is_one_variant_of_defaults() -> None:
    assert parse_grid([], LIMITS, ALIASES) == ((), [{}])


@pytest.mark.parametrize(
    ("option", "says"),
    [
        ("tau", "expected NAME=SPEC"),
        ("=1", "expected NAME=SPEC"),
        ("taux=1", "unknown parameter 'taux'"),
        ("tau=", "no values"),
        ("tau=a:b:c", "'a' is not a number"),
        ("tau=1:2", "start:stop:step"),
        ("tau=100:200:0", "step must be > 0"),
        ("tau=300:200:10", "below start"),
        ("tau=nan", "not finite"),
        ("tau=1,1", "repeated"),
        ("tau=-5", "outside [0, 5000]"),
        ("tau=0:1e9:1", "more than 1000000 values"),
        ("tau=0:1e308:1e-308", "more than 1000000 values"),
    ],
)
def test_bad_options_name_the_option_and_why(option: str, says: str) -> None:
    with pytest.raises(GridError, match="--param") as err:
        parse_grid([option], LIMITS, ALIASES)
    assert says in str(err.value)


def test_a_name_given_twice_and_a_too_large_product_are_refused() -> None:
    with pytest.raises(GridError, match="tau_ms given twice"):
        parse_grid(["tau=1", "tau_ms=2"], LIMITS, ALIASES)
    with pytest.raises(GridError, match="variants"):
        parse_grid(["tau=0:4999:1", "input_torque=-400:400:1"], LIMITS, ALIASES)
