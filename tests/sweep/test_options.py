"""The sweep's option checks, in process: each refusal names its option (the CLI's exit 2)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pytest

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.sweep import options
from bench_server.sweep.batch import Shift

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture(scope="module")
def params() -> Any:
    cfg = load_config(None)
    return load_bench_params(cfg, None)


def test_a_grid_of_aliases_and_defect_factors(params: Any) -> None:
    varied, grid = options.variants(["tau=200,300", "slow_fill.K27=1,2"], params)
    assert varied == ("tau_ms", "slow_fill.K27")
    assert grid[1] == {"tau_ms": 200.0, "slow_fill.K27": 2.0}
    assert len(grid) == 4


@pytest.mark.parametrize(
    ("specs", "says"),
    [
        (["tau=400:100:10"], "tau=400:100:10: stop 100 is below start 400"),
        (["tau=250.5"], "tau_ms must be whole numbers (UDS record), got 250.5"),
        (["sync_time_min_ms=800"], "sync_time_min_ms above sync_time_max_ms in a variant"),
    ],
)
def test_a_bad_grid_is_an_option_error_for_param(params: Any, specs: list[str], says: str) -> None:
    with pytest.raises(options.OptionError) as err:
        options.variants(specs, params)
    assert err.value.option == "--param"
    assert says in err.value.reason
    assert str(err.value) == f"--param: {err.value.reason}"


def test_a_single_swap_shift_names_its_elements(params: Any) -> None:
    shift, off, on = options.shift("3-4", params)
    assert shift == Shift("3", "4")
    gears = params.train.gears
    assert off in gears["3"].elements
    assert off not in gears["4"].elements
    assert on in gears["4"].elements
    assert on not in gears["3"].elements


@pytest.mark.parametrize(
    ("spec", "says"),
    [("3-6", "3-6 is not a single-swap shift"), ("3-11", "gear '11' has no gear byte")],
)
def test_a_bad_shift_is_refused(params: Any, spec: str, says: str) -> None:
    with pytest.raises(options.OptionError, match=says) as err:
        options.shift(spec, params)
    assert err.value.option == "--shift"


def test_a_plan_and_its_refusals() -> None:
    assert options.plan(2, "tcp://127.0.0.1:8786", 4) == options.Plan(2, "tcp://127.0.0.1:8786", 4)
    assert options.plan(1, "local", None).dask == "local"
    for args, option in [
        ((0, None, None), "--workers"),
        ((257, None, None), "--workers"),
        ((1, "foo", None), "--dask"),
        ((1, "tcp://:", None), "--dask"),
        ((1, None, 0), "--chunk"),
    ]:
        with pytest.raises(options.OptionError) as err:
            options.plan(*args)
        assert err.value.option == option


def test_an_output_folder_is_created_or_refused(tmp_path: Path) -> None:
    options.output_folder(tmp_path / "new" / "dir")
    assert (tmp_path / "new" / "dir").is_dir()
    assert list((tmp_path / "new" / "dir").iterdir()) == []  # the probe is gone
    (tmp_path / "summary.json").mkdir()
    with pytest.raises(options.OptionError, match="cannot write into") as err:
        options.output_folder(tmp_path)
    assert err.value.option == "--out"


def test_trace_picks_spread_evenly() -> None:
    assert options.trace_picks(0, 6) == frozenset()
    assert options.trace_picks(10, 0) == frozenset()
    assert options.trace_picks(4, 6) == frozenset(range(4))
    assert options.trace_picks(11, 3) == frozenset({0, 5, 10})
    assert options.trace_picks(100, 1) == frozenset({0})
