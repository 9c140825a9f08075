"""Command-line interface: ``bench-server``.

Sub-commands::

    bench-server run [--config FILE] [--duration S] [--timing-log FILE] [real-time options]
    bench-server timing-report LOG [--png FILE] [--json]
    bench-server audit LOG [--json] [--png FILE] [--pair NAME=A,B ...]
    bench-server check-config FILE [--print]
    bench-server experiment friction        [--config FILE] [--json] [--out DIR] [set-up options]
    bench-server experiment friction-steps  [--config FILE] [--json] [--out DIR]
    bench-server experiment actuator        [--config FILE] [--json] [--out DIR] [--p-set BAR]
    bench-server experiment ratios          [--config FILE] [--json] [--out DIR]
    bench-server experiment overlap-shift   [--config FILE] [--json] [--out DIR] [--tau MS,...]
    bench-server sweep --out DIR [--param NAME=SPEC ...] [--shift FROM-TO] [--workers N] ...
    bench-server bench components           [--json] [--steps N] [--repeat N]
    bench-server bench plant                [--config FILE] [--json] [--seconds S] [--batch N]
    bench-server bench timing               [--config FILE] [--json] [--seconds S] [--sched C]
    bench-server bench sweep | can | modbus | doip [--json] ...

One module per command group: :mod:`.config` (check-config), :mod:`.run` (run,
timing-report), :mod:`.audit`, :mod:`.experiment`, :mod:`.sweep`, :mod:`.bench`;
:mod:`.common` holds what they share (output, configuration loading, the
:class:`~.common.Option` tables).

Exit codes: 0 success, 2 bad configuration or usage (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from bench_server import __version__
from bench_server.cli import audit, bench, config, experiment, fit, run, sweep
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``bench-server``."""
    parser = argparse.ArgumentParser(
        prog="bench-server",
        description="Virtual end-of-line test bench for a 9-speed automatic transmission.",
    )
    parser.add_argument("--version", action="version", version=f"bench-server {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in (config, run, audit, experiment, sweep, fit, bench):  # the order of --help
        group.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the process exit code."""
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except ConfigError as err:
        print(f"bench-server: {err.line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
