"""The run options are declared once: the parser and the config overrides come from one table."""

from __future__ import annotations

import pytest

from bench_server.cli import build_parser
from bench_server.cli.common import overrides
from bench_server.cli.experiment import FRICTION_OPTIONS
from bench_server.cli.run import RUN_OPTIONS
from bench_server.config.loader import load_config


def test_run_flags_become_overrides_of_their_fields() -> None:
    args = build_parser().parse_args(
        ["run", "--fifo", "5", "--cpus", "0,1", "--no-modbus", "--mlock",
         "--spin-margin-us", "501", "--loop", "asyncio"]
    )  # fmt: skip
    assert overrides(args, RUN_OPTIONS) == {
        "runtime.realtime.fifo_priority": (5, "--fifo"),
        "runtime.realtime.cpus": ((0, 1), "--cpus"),
        "runtime.realtime.mlock": (True, "--mlock"),
        "runtime.realtime.spin_margin_s": (0.000501, "--spin-margin-us"),
        "runtime.realtime.event_loop": ("asyncio", "--loop"),
        "modbus.enabled": (False, "--no-modbus"),
    }


def test_no_flags_no_overrides() -> None:
    assert overrides(build_parser().parse_args(["run"]), RUN_OPTIONS) == {}


@pytest.mark.parametrize("opt", [*RUN_OPTIONS, *FRICTION_OPTIONS], ids=lambda o: o.flag)
def test_every_option_names_a_field_of_the_configuration(opt: object) -> None:
    from bench_server.cli.common import Option

    assert isinstance(opt, Option)
    node: object = load_config(None)
    for part in opt.field.split("."):
        assert hasattr(node, part), f"{opt.flag}: {opt.field}"
        node = getattr(node, part)
