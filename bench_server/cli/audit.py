"""``bench-server audit``: the automation's timing from a run's event log."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.cli.common import _emit
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from bench_server.runtime.audit import Pattern


def events_file(log: str) -> Path:
    """Return the event log of ``log``: itself (``.jsonl``), in a folder, or beside a timing log."""
    p = Path(log)
    if p.suffix == ".jsonl":
        return p
    if p.is_dir():
        return p / "events.jsonl"
    return Path(f"{log}.events.jsonl")


def _pair(text: str) -> tuple[str, tuple[Pattern, Pattern]]:
    from bench_server.core.errors import BenchValueError
    from bench_server.runtime.audit import Pattern

    name, eq, ends = text.partition("=")
    a, comma, b = ends.partition(",")
    if not (name and eq and comma):
        raise argparse.ArgumentTypeError(f"{text!r}: NAME=A,B with patterns KIND:NAME[:up|:down]")
    try:
        return name, (Pattern.parse(a), Pattern.parse(b))
    except BenchValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def _cmd_audit(args: argparse.Namespace) -> int:
    from bench_server.runtime.audit import audit, read_events

    path = events_file(args.log)
    try:
        with path.open(encoding="utf-8", newline="") as f:
            _header, rows = read_events(f, str(path))
    except OSError as err:
        raise ConfigError(str(path), "", err.strerror or str(err)) from err
    except UnicodeDecodeError as err:
        raise ConfigError(str(path), "", f"not text: {err.reason}") from err
    except ValueError as err:
        raise ConfigError(str(path), "", str(err).removeprefix(f"{path}: ")) from err
    result = audit(rows, dict(args.pair), args.heartbeat_timeout_s)
    report: dict[str, Any] = result.report
    if args.png:
        report["figures"] = [str(_figure(result.series, Path(args.png)))]
    _emit(report, args.json)
    return 0


def _figure(series: dict[str, list[float]], out: Path) -> Path:
    """One histogram per series (heartbeat period, each pair, each reaction), in ms."""
    import matplotlib as mpl

    mpl.use("Agg")
    from matplotlib.figure import Figure

    cols = 3
    rows = max(1, -(-len(series) // cols))
    fig = Figure(figsize=(5.0 * cols, 3.2 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, (name, values) in zip(axes, series.items(), strict=False):
        if values:
            ax.hist(values, bins=min(100, max(10, len(values) // 4)))
        ax.set_title(f"{name} ({len(values)})", fontsize=9)
        ax.set_xlabel("ms")
    for ax in axes[len(series) :]:
        ax.set_axis_off()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``audit`` to the sub-commands."""
    p = sub.add_parser("audit", help="the automation's timing from a run's event log")
    p.add_argument("log", metavar="LOG", help="the event log, or the timing log beside it")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--png", metavar="FILE", help="write histograms to FILE")
    p.add_argument(
        "--pair",
        metavar="NAME=A,B",
        type=_pair,
        action="append",
        default=[],
        help="intervals from A to the next B, patterns KIND:NAME[:up|:down|=VALUE]",
    )
    p.add_argument(
        "--heartbeat-timeout-s",
        type=float,
        default=1.0,
        metavar="S",
        help="longer gaps between beats are absences, not periods (the PLC's timeout, 1 s)",
    )
    p.set_defaults(func=_cmd_audit)
