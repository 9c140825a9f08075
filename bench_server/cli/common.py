"""What the command groups of ``bench-server`` share: output, configuration, option tables.

An :class:`Option` is a command-line flag that overrides one configuration field.  A command
declares its options once, as a tuple of them; :func:`add_options` builds the argparse
arguments from that tuple and :func:`overrides` the ``{field: (value, flag)}`` mapping that
:func:`~bench_server.config.loader.load_config` applies.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.config.loader import load_config

if TYPE_CHECKING:
    import argparse
    from collections.abc import Callable, Iterable

    from bench_server.config.schema import BenchConfig


@dataclass(frozen=True, slots=True)
class Option:
    """One flag that overrides one configuration field.

    :param flag: the option, e.g. ``--fifo``; its argparse attribute is derived from it.
    :param field: dotted configuration field it overrides, e.g. ``runtime.realtime.cpus``.
    :param help: help text (the field is appended in brackets).
    :param type: argparse ``type`` (parser of the text); ``None`` keeps the string.
    :param metavar: argparse ``metavar``; ``None`` for flags without a value.
    :param const: for a flag without a value: the value it stores (``store_const``).
    :param choices: argparse ``choices``.
    :param convert: applied to the parsed value before it overrides the field (units).
    :param negatable: a boolean flag with a ``--no-`` twin (``--dma-latency`` and
        ``--no-dma-latency``), for a field that is on by default.
    """

    flag: str
    field: str
    help: str
    type: Callable[[str], Any] | None = None
    metavar: str | None = None
    const: bool | None = None
    choices: tuple[str, ...] | None = None
    convert: Callable[[Any], Any] | None = None
    negatable: bool = False

    @property
    def dest(self) -> str:
        """The argparse attribute: ``--timer-slack-ns`` -> ``timer_slack_ns``."""
        return self.flag.lstrip("-").replace("-", "_")

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        """Add this option to ``parser`` (default ``None``: the configuration decides)."""
        help_ = f"{self.help} [{self.field}]"
        if self.negatable:
            from argparse import BooleanOptionalAction

            parser.add_argument(self.flag, action=BooleanOptionalAction, default=None, help=help_)
            return
        if self.const is not None:
            parser.add_argument(self.flag, action="store_const", const=self.const, help=help_)
            return
        kwargs: dict[str, Any] = {"metavar": self.metavar, "help": help_}
        if self.type is not None:
            kwargs["type"] = self.type
        if self.choices is not None:
            kwargs["choices"] = list(self.choices)
        parser.add_argument(self.flag, **kwargs)


def add_options(parser: argparse.ArgumentParser, options: Iterable[Option]) -> None:
    """Add every option of a table to ``parser``, in table order."""
    for opt in options:
        opt.add_to(parser)


def overrides(args: argparse.Namespace, options: Iterable[Option]) -> dict[str, tuple[object, str]]:
    """Return ``{dotted field: (value, flag)}`` of the options given on the command line."""
    out: dict[str, tuple[object, str]] = {}
    for opt in options:
        value = getattr(args, opt.dest, None)
        if value is not None:
            out[opt.field] = (value if opt.convert is None else opt.convert(value), opt.flag)
    return out


def load(args: argparse.Namespace, options: Iterable[Option] = ()) -> BenchConfig:
    """Load ``args.config`` with the overrides of the given options applied."""
    return load_config(args.config, overrides(args, options))


def plant_params(args: argparse.Namespace) -> Any:
    """Return the bench parameters of ``args.config`` (transmission and all)."""
    from bench_server.config.plant import load_bench_params

    return load_bench_params(load_config(args.config), args.config)


def _finite(obj: Any) -> Any:
    """Replace non-finite floats by ``None`` so that the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _flat(obj: Any, prefix: str = "") -> list[str]:
    if isinstance(obj, dict):
        lines: list[str] = []
        for k, v in obj.items():
            lines += _flat(v, f"{prefix}.{k}" if prefix else str(k))
        return lines
    if isinstance(obj, list) and obj and isinstance(obj[0], dict):
        lines = []
        for i, v in enumerate(obj):
            lines += _flat(v, f"{prefix}[{i}]")
        return lines
    if isinstance(obj, float):
        return [f"{prefix} = {obj:.6g}"]
    return [f"{prefix} = {obj}"]


def _emit(result: dict[str, Any], as_json: bool) -> None:
    clean = _finite(result)
    if as_json:
        print(json.dumps(clean, indent=2, allow_nan=False))
    else:
        print("\n".join(_flat(clean)))


def with_figures(
    args: argparse.Namespace, result: dict[str, Any], draw: Callable[[Path], list[Path]]
) -> None:
    """Draw the figures into ``--out`` if given and list them in ``result``."""
    if args.out is not None:
        result["figures"] = [str(p) for p in draw(Path(args.out))]


def common(p: argparse.ArgumentParser, config: bool = True, out: bool = True) -> None:
    """``--config``, ``--json`` and ``--out`` of the experiments and benchmarks."""
    if config:
        p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    if out:
        p.add_argument("--out", metavar="DIR", help="write PNG figures into DIR")
