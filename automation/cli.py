"""``bench-automation``: run a test plan against a running bench, write the verdicts."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from automation import __version__
from automation.bench import Bench, BenchError
from automation.plan import PlanError, load_plan
from automation.procedures import run
from automation.report import as_dict, write_json, write_junit

if TYPE_CHECKING:
    from collections.abc import Sequence

#: (option, attribute, dotted plan field)
OPTIONS = (
    ("--modbus-host", "modbus_host", "modbus.host"),
    ("--modbus-port", "modbus_port", "modbus.port"),
    ("--plc", "plc", "plc"),
    ("--s7-host", "s7_host", "s7.host"),
    ("--s7-port", "s7_port", "s7.port"),
    ("--can-interface", "can_interface", "can.interface"),
    ("--can-channel", "can_channel", "can.channel"),
    ("--can-host", "can_host", "can.host"),
    ("--can-port", "can_port", "can.port"),
    ("--uds-transport", "uds_transport", "uds.transport"),
    ("--doip-host", "doip_host", "uds.doip_host"),
    ("--doip-port", "doip_port", "uds.doip_port"),
)


def _matrix(args: argparse.Namespace) -> int:
    from automation.matrix import markdown, measure, parse_defect

    try:
        plan = load_plan(args.plan)
        defects = [parse_defect(d) for d in args.defect]
    except (PlanError, ValueError) as err:
        print(f"bench-automation: {err}", file=sys.stderr)
        return 2
    rows = measure(Path(args.plan), defects, workers=args.workers)
    print(markdown(rows, plan.procedures))
    if args.json:
        data = [
            {"kind": k, "element": e, "failing": sorted(r.failing)} for (k, e), r in rows.items()
        ]
        Path(args.json).write_text(json.dumps(data, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Exit 0 when every procedure passed, 1 when one failed, 2 when the plan or bench is bad."""
    ap = argparse.ArgumentParser(prog="bench-automation", description=__doc__)
    ap.add_argument("--version", action="version", version=f"bench-automation {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a test plan")
    r.add_argument("plan", metavar="PLAN", help="test plan (TOML)")
    r.add_argument("--json", metavar="FILE", help="write the results as JSON")
    r.add_argument("--junit", metavar="FILE", help="write the results as JUnit XML")
    r.add_argument("--only", metavar="P,Q", help="run only these procedures (comma-separated)")
    for flag, attr, _ in OPTIONS:
        r.add_argument(flag, dest=attr, type=int if flag.endswith("-port") else str)
    m = sub.add_parser("matrix", help="measure a plan's detection matrix on local servers")
    m.add_argument("plan", metavar="PLAN", help="test plan (TOML)")
    m.add_argument("--defect", action="append", default=[], metavar="KIND:ELEMENT",
                   help="a UUT defect to inject (repeat); the good unit always runs")  # fmt: skip
    m.add_argument("--workers", type=int, default=1, help="servers at once (default 1)")
    m.add_argument("--json", metavar="FILE", help="write the matrix as JSON")
    args = ap.parse_args(argv)
    if args.command == "matrix":
        return _matrix(args)
    over = {d: getattr(args, a) for _, a, d in OPTIONS if getattr(args, a) is not None}
    if args.only:
        over["procedures"] = [p.strip() for p in args.only.split(",") if p.strip()]
    try:
        plan = load_plan(args.plan, **over)
    except PlanError as err:
        print(f"bench-automation: {err}", file=sys.stderr)
        return 2
    try:
        bench = Bench(plan)
    except BenchError as err:
        print(f"bench-automation: {err}", file=sys.stderr)
        return 2
    try:
        results = run(bench, plan.procedures)
    finally:
        bench.close()
    if args.json:
        write_json(results, Path(args.json))
    if args.junit:
        write_junit(results, Path(args.junit), plan.name)
    for p in results:
        why = f": {p.error}" if p.error else ""
        print(f"{'PASS' if p.passed else 'FAIL'} {p.name} ({p.duration_s:.1f} s){why}")
        for s in p.steps:
            if not s.passed:
                print(f"     {s.name}: {s.value} {s.unit} not in [{s.low}, {s.high}]")
    summary = as_dict(results)
    print(json.dumps({"passed": summary["passed"]}))
    return 0 if summary["passed"] else 1
