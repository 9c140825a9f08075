"""Table 2 as a bench measures it: the ratios from the dyno encoders and the TCU's sensors.

``experiment ratios`` (sensors on by default, ``--sensors`` forces them) reads the same runs
through the ``[sensors]`` sensors: each
static ratio from measured speeds must lie within the tolerance their resolution allows
(``|design| (q_in + q_out)``), and the plant's own figures stay those of the plain run.
"""

from __future__ import annotations

import math

import pytest

from tests.cli.test_plant_experiments import GEARS, cli_json

SIGNALS = ("encoder", "tcu")


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    off = tmp_path_factory.mktemp("ratios") / "off.toml"
    off.write_text("[sensors]\nenabled = false\n")  # the default bench, exact speeds only
    return cli_json("experiment", "ratios", "--config", str(off), "--json"), cli_json(
        "experiment", "ratios", "--json"
    )


def test_the_plant_figures_are_those_of_the_plain_run(both: tuple[dict, dict]) -> None:
    off, on = both
    assert "resolution" not in off
    assert all("measured" not in g for g in off["gears"].values())
    for name in GEARS:
        measured = {k: v for k, v in on["gears"][name].items() if k != "measured"}
        assert measured == off["gears"][name]
    assert on["max_dynamic_abs_dev"] == off["max_dynamic_abs_dev"]


@pytest.mark.parametrize("gear", GEARS)
def test_measured_static_ratios_lie_within_the_resolution(
    both: tuple[dict, dict], gear: str
) -> None:
    g = both[1]["gears"][gear]
    for sig in SIGNALS:
        m = g["measured"][sig]
        for key in ("static_100", "static_500"):
            if g[key] is None:
                assert key not in m
                continue
            assert m[f"{key}_dev"] == pytest.approx(m[key] - g["design"], abs=1e-15)
            assert abs(m[f"{key}_dev"]) <= m[f"{key}_tolerance"]
        assert m["dynamic_max_abs_dev"] > 0.0
    # the encoders' quantum (1e-3 per speed) hides the plant's dynamic deviation (~1e-4)
    assert g["measured"]["encoder"]["dynamic_max_abs_dev"] > g["dynamic_max_abs_dev"]
    # the TCU's 20 ms windows resolve 20 times finer than the encoders' 1 ms ones
    tol = g["measured"]["tcu"]["static_100_tolerance"]
    assert tol == pytest.approx(g["measured"]["encoder"]["static_100_tolerance"] / 20, rel=0.05)


def test_resolution_of_each_signal(both: tuple[dict, dict]) -> None:
    res = both[1]["resolution"]
    assert res["encoder"]["min_speed_rad_s"] == pytest.approx(math.pi / (2 * 1024 * 1e-3))
    assert res["tcu_input"]["min_speed_rad_s"] == pytest.approx(math.pi / (2 * 60 * 0.02))
    assert res["encoder"]["relative_quantum"]["100"] == pytest.approx(1e-3, rel=0.02)
    assert res["tcu_output"]["relative_quantum"]["100"] == pytest.approx(5e-5, rel=0.01)
