"""The signal catalog: one declaration per signal, checks that name the signal and its range."""

from __future__ import annotations

import math

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.plc import load_tag_map
from bench_server.config.station import build_catalog
from bench_server.core.errors import BenchError
from bench_server.core.signals import (
    Catalog,
    InvalidValueError,
    Signal,
    UnknownSignalError,
    unit_of,
)
from bench_server.plc.program import INPUT_NAMES, VALUE_NAMES


@pytest.mark.parametrize(
    ("sig", "value", "expect"),
    [
        (Signal("on", "plc", "bool", writable=True), True, True),
        (Signal("n", "plc", "int", "", True, 0, 65535), 65535, 65535.0),
        (Signal("n", "plc", "int", "", True, 0, 65535), 0, 0.0),
        (Signal("x", "plc", "float", "bar", True, 0.0, 16.0), 16.0, 16.0),
        (Signal("x", "plc", "float", "bar", True, None, None), -1e300, -1e300),
        (Signal("g", "tcu.command", "enum", writable=True, choices=("none", "3")), "3", "3"),
    ],
)
def test_values_in_range_pass_as_their_kind(sig: Signal, value: object, expect: object) -> None:
    got = sig.check(value)
    assert got == expect
    assert type(got) is type(expect)


U16 = Signal("n", "plc", "int", "", True, 0, 65535)
BAR = Signal("x", "p", "float", "bar", True, 0.0, 16.0)
HALF = Signal("x", "p", "float", "bar", True, 0.0, None)
ANY = Signal("x", "p", "float")
GEAR = Signal("g", "t", "enum", choices=("none", "3"))
UNBOUNDED = "x needs a finite number (a number in [-inf, inf]), got"


@pytest.mark.parametrize(
    ("sig", "value", "message"),
    [
        (Signal("on", "plc", "bool"), 1.0, "on needs true or false, got 1.0"),
        (U16, -1, "n needs an integer in [0, 65535], got -1"),
        (U16, 65536, "n needs an integer in [0, 65535], got 65536"),
        (U16, 2.5, "n needs an integer in [0, 65535], got 2.5"),
        (BAR, 16.5, "x needs a number in [0, 16] bar, got 16.5"),
        (HALF, -0.1, "x needs a number in [0, inf] bar, got -0.1"),
        (ANY, math.nan, f"{UNBOUNDED} nan"),
        (ANY, True, f"{UNBOUNDED} True"),
        (ANY, "1", f"{UNBOUNDED} '1'"),
        (GEAR, "4", "unknown g '4'; one of: none | 3"),
        (GEAR, 3, "g needs one of none | 3, got 3"),
    ],
)  # fmt: skip
def test_refusals_name_the_signal_and_its_range(sig: Signal, value: object, message: str) -> None:
    with pytest.raises(InvalidValueError) as info:
        sig.check(value)
    assert str(info.value) == message
    assert isinstance(info.value, BenchError)
    assert isinstance(info.value, ValueError)


def test_the_label_of_an_alias_names_what_the_caller_wrote() -> None:
    sig = Signal("output_speed_set_rad_s", "plc", "float", "rad/s", True, 0.0, 600.0)
    with pytest.raises(
        InvalidValueError, match=r"^output_speed_rad_s needs a number in \[0, 600\]"
    ):
        sig.check(601.0, "output_speed_rad_s")


def test_lookup_by_owner_in_order_and_a_name_declared_twice() -> None:
    a, b = Signal("pressure_bar.K81", "plant"), Signal("pressure_bar.K81", "tcu.command")
    cat = Catalog((a, b, Signal("w", "plant")))
    assert cat.find("pressure_bar.K81", ("tcu.command", "plant")) is b
    assert cat.find("pressure_bar.K81", ("plant",)) is a
    assert cat.find("w", ("tcu.command",)) is None
    assert cat.index(b) == 1
    assert cat.names(("plant",)) == ["pressure_bar.K81", "w"]
    with pytest.raises(
        UnknownSignalError, match=r"^unknown signal 'q'; known: pressure_bar.K81, w$"
    ):
        cat.get("q", ("plant",))
    with pytest.raises(ValueError, match=r"signal plant\.w declared twice"):
        Catalog((a, Signal("w", "plant"), Signal("w", "plant")))


@pytest.mark.parametrize(
    ("name", "unit"),
    [("pressure_bar.K81", "bar"), ("shaft_speed_rad_s.W3", "rad/s"), ("input_torque_set_nm", "N*m"),
     ("loss_power_w", "W"), ("oil_temperature_c", "degC"), ("w_in_rpm", "rpm"), ("sim_time_s", "s"),
     ("status_word", ""), ("actuator_states", "")],
)  # fmt: skip
def test_units_come_from_the_end_of_the_name(name: str, unit: str) -> None:
    assert unit_of(name) == unit


def test_the_built_catalog_takes_ranges_from_the_tag_map_and_the_type() -> None:
    cfg = load_config()
    params = load_bench_params(cfg)
    tags = {t.name: t for t in load_tag_map()}
    cat = build_catalog(params, list(tags.values()))
    for n in INPUT_NAMES:
        sig = cat.get(n, ("plc",))
        assert sig.writable
        if sig.kind == "float":
            assert (sig.minimum, sig.maximum) == (tags[n].minimum, tags[n].maximum)
    assert (cat.get("heartbeat", ("plc",)).minimum, cat.get("heartbeat", ("plc",)).maximum) == (
        0,
        65535,
    )
    assert not any(cat.get(n, ("plc",)).writable for n in VALUE_NAMES)
    top = max(params.elements[0].actuator.valve.y)
    for el in params.train.element_names:
        cmd = cat.get(f"pressure_bar.{el}", ("tcu.command",))
        assert (cmd.writable, cmd.minimum, cmd.maximum, cmd.unit) == (True, 0.0, top, "bar")
        assert not cat.get(f"pressure_bar.{el}", ("plant",)).writable
        assert not cat.get(f"state.{el}", ("tcu",)).writable
    assert cat.get("gear", ("tcu.command",)).choices == ("none", *params.train.gears)
