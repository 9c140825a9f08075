"""``bench-server sweep``: a test procedure over a parameter grid, in process.

The options are checked by :mod:`bench_server.sweep.options`; this module maps its
:class:`~bench_server.sweep.options.OptionError` to exit code 2, runs the sweep with a
progress bar and writes the results.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.cli.common import _emit, _finite
from bench_server.config.loader import load_config
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from bench_server.sweep.options import OptionError


def _usage(err: OptionError) -> ConfigError:
    return ConfigError("command line", err.option, err.reason)


def _cmd_sweep(args: argparse.Namespace) -> int:
    """``bench-server sweep``: the test procedure per variant, faster than real time."""
    import time

    from bench_server.config.plant import load_bench_params
    from bench_server.plant.kernel import BatchBench
    from bench_server.plant.ports import PlantInputs
    from bench_server.sweep import options, report
    from bench_server.sweep.run import SweepError, run_sweep

    t0 = time.perf_counter()
    cfg = load_config(args.config)
    params = load_bench_params(cfg, args.config)
    out = Path(args.out)
    try:
        procedure = "timed" if args.procedure == "timed" else "routine"
        varied, variants = options.variants(args.param, params, procedure)
        shift, off, on = options.shift(args.shift, params)
        shift = replace(shift, procedure=procedure)
        plan = options.plan(args.workers, args.dask, args.chunk)
        options.output_folder(out)
    except options.OptionError as err:
        raise _usage(err) from err
    # load the compiled kernel once here: forked workers inherit it
    warm = BatchBench(params, 1)
    warm.step_all([PlantInputs((0.0,) * len(params.elements))])
    show = sys.stderr.isatty() if args.progress is None else args.progress
    from tqdm import tqdm

    bar = tqdm(total=len(variants), unit="variant", disable=not show, file=sys.stderr)
    try:
        rows, info = run_sweep(
            cfg, params, shift, variants, plan,
            traces=options.trace_picks(len(variants), args.traces), progress=bar.update,
        )  # fmt: skip
    except SweepError as err:
        bar.close()
        print(f"bench-server: sweep: {err}", file=sys.stderr)
        if err.rows:  # what finished is not lost
            report.write_csv(err.rows, out / "results.csv")
            print(f"bench-server: sweep: {len(err.rows)} finished variants in "
                  f"{out / 'results.csv'}", file=sys.stderr)  # fmt: skip
        return 1
    bar.close()
    files = [report.write_csv(rows, out / "results.csv")]
    if not args.no_figures and rows:
        files += report.figures(rows, varied, out)
    passed = [r for r in rows if r["verdict"] == "pass"]
    summary: dict[str, Any] = {
        "procedure": "overlap-shift" if procedure == "routine" else "overlap-shift-timed",
        "shift": f"{shift.from_gear}->{shift.to_gear}",
        "off_going_c1": off,
        "on_coming_c2": on,
        "varied": list(varied),
        "passed": len(passed),
        "failed": len(rows) - len(passed),
        "errors": sum(1 for r in rows if r["error"]),
        "verdicts": {k: sum(r["verdict"] == k for r in rows) for k in ("pass", "fail", "error")},
        **info,
        "command_s": time.perf_counter() - t0,
        "files": [str(f) for f in files] + [str(out / "summary.json")],
    }
    if len(varied) == 1 and passed:
        xs = [float(r[varied[0]]) for r in passed]
        summary[f"pass_{varied[0]}"] = [min(xs), max(xs)]
    report.write_summary(_finite(summary), out / "summary.json")
    if info["interrupted"]:
        print(
            f"bench-server: sweep: interrupted after {len(rows)} of {len(variants)} variants; "
            f"their results are in {out}",
            file=sys.stderr,
        )
        return 130
    n_err = summary["verdicts"]["error"]
    errors = f" (of them {n_err} with verdict error: communication)" if n_err else ""
    if args.json:
        _emit(summary, True)
    else:
        print(
            f"{len(rows)} variants, {len(passed)} pass, {len(rows) - len(passed)} fail"
            f"{errors}; "
            f"{info['wall_s']:.1f} s on {info['workers']} worker(s) ({info['backend']}): "
            f"{info['variants_per_s']:.1f} variants/s, {info['real_time_factor']:.0f}x real time"
        )
        print(f"results: {out / 'results.csv'}")
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``sweep`` to the sub-commands."""
    sw = sub.add_parser(
        "sweep", help="a test procedure over a parameter grid, in process, faster than real time"
    )
    sw.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    sw.add_argument(
        "--procedure", choices=["overlap-shift", "routine", "timed"], default="overlap-shift",
        help="test procedure: overlap-shift (= routine: the automation's overlap_upshift, "
        "tau timed by the TCU's routine 0x0201) or timed (the same shift, tau timed by the "
        "procedure, pressures over CAN command frames); in process",
    )  # fmt: skip
    sw.add_argument(
        "--param", action="append", default=[], metavar="NAME=SPEC",
        help="parameter and values: start:stop:step, a,b,c or one value; repeat for a grid. "
        "Names: tau (ms), input_torque (N*m), speed (rad/s), hold_bar, settle_s, duration_s, "
        "sync_time_min_ms, sync_time_max_ms, max_torque_dip_nm, max_torque_peak_nm, "
        "max_tie_up_ms, tie_up_contact_bar, <defect>.<element>; communication factors: "
        "cmd_delay_ms, cmd_jitter_ms, answer_delay_ms, answer_jitter_ms, can_loss, "
        "can_loss_burst (timed), uds_loss (routine), seed",
    )  # fmt: skip
    sw.add_argument("--shift", default="3-4", metavar="FROM-TO", help="single-swap shift (3-4)")
    sw.add_argument("--out", metavar="DIR", required=True, help="results.csv, figures, summary")
    sw.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    sw.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1,
        help="worker processes (default: one per CPU)",
    )  # fmt: skip
    sw.add_argument(
        "--dask", metavar="local|tcp://HOST:PORT",
        help="run on Dask: 'local' starts a LocalCluster of --workers processes, "
        "an address uses a running scheduler",
    )  # fmt: skip
    sw.add_argument("--chunk", type=int, metavar="N", help="variants per lockstep batch")
    sw.add_argument(
        "--traces", type=int, default=6, metavar="N", help="variants traced for traces.png"
    )
    sw.add_argument("--no-figures", action="store_true", help="CSV and summary only")
    sw.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=None,
        help="progress bar on stderr (default: when stderr is a terminal)",
    )  # fmt: skip
    sw.set_defaults(func=_cmd_sweep)
