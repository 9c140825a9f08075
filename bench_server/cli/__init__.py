"""Command-line interface: ``bench-server``.

Sub-commands::

    bench-server run [--config FILE] [--duration S] [--timing-log FILE] [real-time options]
    bench-server timing-report LOG [--png FILE] [--json]
    bench-server check-config FILE [--print]
    bench-server experiment friction        [--config FILE] [--json] [--out DIR] [set-up options]
    bench-server experiment friction-steps  [--config FILE] [--json] [--out DIR]
    bench-server experiment actuator        [--config FILE] [--json] [--out DIR] [--p-set BAR]
    bench-server experiment ratios          [--config FILE] [--json] [--out DIR]
    bench-server experiment overlap-shift   [--config FILE] [--json] [--out DIR] [--tau MS,...]
    bench-server bench components           [--json] [--steps N] [--repeat N]
    bench-server bench plant                [--config FILE] [--json] [--seconds S] [--batch N]
    bench-server bench timing               [--config FILE] [--json] [--seconds S] [--sched C]

Exit codes: 0 success, 2 bad configuration or usage (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server import __version__
from bench_server.config.loader import load_config
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from bench_server.config.schema import BenchConfig

#: run options: (flag, argparse attribute, dotted config field)
RUN_OPTIONS: tuple[tuple[str, str, str], ...] = (
    ("--duration", "duration", "runtime.duration_s"),
    ("--timing-log", "timing_log", "runtime.timing_log"),
    ("--fifo", "fifo", "runtime.realtime.fifo_priority"),
    ("--cpus", "cpus", "runtime.realtime.cpus"),
    ("--mlock", "mlock", "runtime.realtime.mlock"),
    ("--timer-slack-ns", "timer_slack_ns", "runtime.realtime.timer_slack_ns"),
    ("--dma-latency", "dma_latency", "runtime.realtime.cpu_dma_latency"),
    ("--loop", "loop", "runtime.realtime.event_loop"),
    ("--telemetry", "telemetry", "telemetry.endpoint"),
    ("--control", "control", "control.endpoint"),
    ("--socketcand-port", "socketcand_port", "socketcand.port"),
    ("--can-interface", "can_interface", "can.interface"),
    ("--can-channel", "can_channel", "can.channel"),
    ("--modbus-port", "modbus_port", "modbus.port"),
    ("--no-modbus", "no_modbus", "modbus.enabled"),
    ("--opcua-endpoint", "opcua_endpoint", "opcua.endpoint"),
    ("--no-opcua", "no_opcua", "opcua.enabled"),
    ("--record", "record", "record.dir"),
)

#: friction set-up options: (flag, dotted config field, help)
FRICTION_OPTIONS: tuple[tuple[str, str, str], ...] = (
    ("--mass", "friction_benchmark.mass_kg", "sliding mass m (kg)"),
    ("--spring", "friction_benchmark.spring_n_m", "spring stiffness c (N/m)"),
    ("--velocity", "friction_benchmark.drive_speed_m_s", "spring-end speed v_d (m/s)"),
    ("--f-stick", "friction_benchmark.f_stick_n", "stick (peak) friction force (N)"),
    ("--f-slip", "friction_benchmark.f_slip_n", "slip friction force (N)"),
    ("--duration", "friction_benchmark.duration_s", "simulated time (s)"),
    ("--tanh-v0", "friction_benchmark.tanh_v0_m_s", "tanh model speed scale v0 (m/s)"),
    ("--h", "solver.step_s", "explicit-Euler step (s)"),
    ("--k-pi", "friction.k_pi_n_s_m", "kpki PI gain K_PI (N*s/m)"),
    ("--ti", "friction.ti_s", "kpki integral time Ti (s)"),
    ("--v0-plus", "friction.v0_plus_m_s", "stick -> slip speed v0+ (m/s)"),
    ("--v0-minus", "friction.v0_minus_m_s", "slip -> stick speed v0- (m/s)"),
)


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


def _overrides(args: argparse.Namespace) -> dict[str, tuple[object, str]]:
    out: dict[str, tuple[object, str]] = {}
    for flag, dotted, _help in FRICTION_OPTIONS:
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value is not None:
            out[dotted] = (value, flag)
    return out


def _config(args: argparse.Namespace) -> BenchConfig:
    return load_config(args.config, _overrides(args))


def _cpus(text: str) -> tuple[int, ...]:
    try:
        cpus = tuple(int(c) for c in text.split(",") if c.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"CPU list like 1 or 0,1: {err}") from err
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError("CPU list like 1 or 0,1")
    return cpus


def _cmd_check(args: argparse.Namespace) -> int:
    from bench_server.app import build_image, build_matrix, check_defects
    from bench_server.config.plant import load_bench_params

    cfg = load_config(args.file)
    # what run would read besides the file: transmission, DBC and mapping, PLC tag map
    params = load_bench_params(cfg, args.file)
    if cfg.can.enabled:
        build_matrix(cfg, params, args.file)
    build_image(cfg, args.file, params)
    check_defects(cfg, params)
    if args.print:
        print(json.dumps(cfg.model_dump(mode="json"), indent=2))
    else:
        print(f"{args.file}: ok")
    return 0


def _with_figures(
    args: argparse.Namespace, result: dict[str, Any], draw: Callable[[Path], list[Path]]
) -> None:
    if args.out is not None:
        result["figures"] = [str(p) for p in draw(Path(args.out))]


def _cmd_friction(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, friction

    result, traces = friction.run(_config(args))
    _with_figures(args, result, lambda out: figures.friction_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_friction_steps(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, friction_steps

    result, traces = friction_steps.run(_config(args))
    _with_figures(args, result, lambda out: figures.friction_steps_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_actuator(args: argparse.Namespace) -> int:
    from bench_server.experiments import actuator, figures

    if not math.isfinite(args.p_set) or args.p_set <= 0.0:
        raise ConfigError(
            "option --p-set", "p_set_bar", f"must be a positive pressure, got {args.p_set}"
        )
    result, traces = actuator.run(load_config(args.config), p_set_bar=args.p_set)
    _with_figures(args, result, lambda out: figures.actuator_figure(traces, out))
    _emit(result, args.json)
    return 0


def _plant_params(args: argparse.Namespace) -> Any:
    from bench_server.config.plant import load_bench_params

    return load_bench_params(load_config(args.config), args.config)


def _cmd_ratios(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, ratios

    params = _plant_params(args)
    result, traces = ratios.run(params)
    design = {g: v["design"] for g, v in result["gears"].items()}
    _with_figures(
        args, result, lambda out: figures.ratios_figure(traces, design, params.cycle_s, out)
    )
    _emit(result, args.json)
    return 0


def _taus(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) / 1e3 for v in text.split(",") if v.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--tau takes ms values like 150,200: {err}") from err
    if not values or any(not math.isfinite(v) or v < 0.0 for v in values):
        raise argparse.ArgumentTypeError("--tau takes non-negative ms values like 150,200")
    return values


def _cmd_overlap(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, overlap_shift

    params = _plant_params(args)
    setup = overlap_shift.ShiftSetup(
        from_gear=args.from_gear,
        to_gear=args.to_gear,
        taus_s=args.tau,
        output_speed_rad_s=args.speed,
        input_torque_nm=args.torque,
    )
    try:
        overlap_shift.swap(params, setup.from_gear, setup.to_gear)
    except ValueError as err:
        raise ConfigError("command line", "--from-gear/--to-gear", str(err)) from err
    result, traces = overlap_shift.run(params, setup)
    _with_figures(args, result, lambda out: figures.overlap_shift_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_bench_plant(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import plant

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)) or args.batch < 1:
        raise ConfigError("command line", "--seconds/--batch", "must be positive")
    _emit(plant.run(_plant_params(args), args.seconds, args.batch), args.json)
    return 0


def _cmd_bench_sweep(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import sweep_bench

    if args.variants < 1:
        raise ConfigError("command line", "--variants", f"must be >= 1, got {args.variants}")
    try:
        workers = tuple(int(w) for w in args.workers.split(","))
    except ValueError:
        workers = ()
    if not workers or min(workers) < 1:
        raise ConfigError(
            "command line", "--workers", f"worker counts like 1,2, got {args.workers!r}"
        )
    cfg = load_config(args.config)
    from bench_server.config.plant import load_bench_params

    params = load_bench_params(cfg, args.config)
    from bench_server.sweep.run import SweepError

    try:
        res = sweep_bench.run(cfg, params, args.variants, workers, args.dask)
    except SweepError as err:
        print(f"bench-server: bench sweep: {err}", file=sys.stderr)
        return 1
    _emit(res, args.json)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from bench_server.app import run_server
    from bench_server.config.plant import load_bench_params

    overrides = {
        dotted: (getattr(args, attr), flag)
        for flag, attr, dotted in RUN_OPTIONS
        if getattr(args, attr) is not None
    }
    if args.spin_margin_us is not None:
        overrides["runtime.realtime.spin_margin_s"] = (
            args.spin_margin_us / 1e6,  # 501 us -> 0.000501 s, not 0.0005009999999999999
            "--spin-margin-us",
        )
    cfg = load_config(args.config, overrides)
    params = load_bench_params(cfg, args.config)
    log = cfg.runtime.timing_log
    if cfg.record.dir is not None:
        try:
            Path(cfg.record.dir).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError("option --record", "record.dir", str(err)) from err
        if args.timing_log is None:  # the whole run in one folder
            log = str(Path(cfg.record.dir) / "timing.bstl")
    duration = cfg.runtime.duration_s

    def report(options: dict[str, Any]) -> None:
        print(
            f"bench-server: plant {len(params.elements)} shift elements, cycle "
            f"{params.cycle_s * 1e3:g} ms = {params.substeps} x {params.h_s * 1e3:g} ms; "
            f"log {log or 'none'}; Ctrl-C or SIGTERM stops. In effect?",
            file=sys.stderr,
        )
        for name, rep in options.items():
            state = "yes" if rep.get("effective") else "no "
            print(f"bench-server:   {name:<16} {state} {rep.get('detail', '')}", file=sys.stderr)

    result = run_server(cfg, params, log, duration, report, config_path=args.config)
    s = result.summary
    lat = s["latency"]

    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f}"

    line = (
        f"bench-server: stopped after {s['cycles']} cycles ({s['duration_s']:.1f} s): "
        f"latency p50 {fmt(lat['p50_us'])} us, p99 {fmt(lat['p99_us'])} us, "
        f"max {fmt(lat['max_us'])} us; overruns {s['overruns']}, skipped {s['skipped']}; "
        f"telemetry drops {s['telemetry_drops']}; log {log or 'none'}"
    )
    print(line)
    if result.error:
        print(f"bench-server: error: {result.error}", file=sys.stderr)
    return result.exit_code


def _cmd_timing_report(args: argparse.Namespace) -> int:
    from bench_server.runtime.timing_log import read_log, summary

    try:
        header, recs = read_log(args.log)
    except (OSError, ValueError) as err:
        raise ConfigError(str(args.log), "", str(err)) from err
    result = summary(header, recs)
    if args.png:
        from bench_server.experiments.figures import timing_figure

        result["figures"] = [str(p) for p in timing_figure(header, recs, Path(args.png))]
    _emit(result, args.json)
    return 0


def _cmd_bench_timing(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import timing
    from bench_server.config.plant import load_bench_params

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)):
        raise ConfigError("command line", "--seconds", "must be positive")
    cfg = load_config(args.config)
    params = load_bench_params(cfg, args.config)
    scheds = ["other", "fifo"] if args.sched == "both" else [args.sched]
    runs = [timing.run(cfg, params, args.seconds, s) for s in scheds]
    _emit(runs[0] if len(runs) == 1 else {"runs": runs}, args.json)
    return 0


def _cmd_bench_can(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import can_bench

    if args.requests < 1 or not (args.flood_s > 0.0 and math.isfinite(args.flood_s)):
        raise ConfigError("command line", "--requests/--flood-s", "must be positive")
    _emit(can_bench.run(args.requests, args.flood_s), args.json)
    return 0


def _cmd_bench_modbus(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import modbus_bench

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)) or args.clients < 1:
        raise ConfigError("command line", "--seconds/--clients", "must be positive")
    if not (0.0 < args.rate_hz <= 1000.0):
        raise ConfigError("command line", "--rate-hz", "must be in (0, 1000]")
    _emit(modbus_bench.run(args.seconds, args.clients, args.rate_hz), args.json)
    return 0


def _cmd_bench_components(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import components

    if args.steps <= 0 or args.repeat <= 0:
        raise ConfigError("command line", "--steps/--repeat", "must be positive integers")
    _emit(components.run(steps=args.steps, repeat=args.repeat), args.json)
    return 0


def _trace_picks(n: int, k: int) -> frozenset[int]:
    if n == 0 or k <= 0:
        return frozenset()
    if k >= n:
        return frozenset(range(n))
    step = (n - 1) / max(1, k - 1)
    return frozenset(round(i * step) for i in range(k))


def _cmd_sweep(args: argparse.Namespace) -> int:
    """``bench-server sweep``: the test procedure per variant, faster than real time."""
    import time

    from bench_server.config.plant import load_bench_params
    from bench_server.plant.kernel import BatchBench
    from bench_server.plant.ports import PlantInputs
    from bench_server.sweep import overlap, report
    from bench_server.sweep.batch import Shift
    from bench_server.sweep.grid import GridError, parse_grid
    from bench_server.sweep.run import Plan, SweepError, run_sweep

    t0 = time.perf_counter()
    cfg = load_config(args.config)
    params = load_bench_params(cfg, args.config)
    from bench_server.plant.defects import KINDS

    limits = {k: (lo, hi) for k, (_d, lo, hi) in overlap.PARAMS.items()}
    limits |= overlap.defect_params(KINDS, params.train.element_names)
    try:
        varied, variants = parse_grid(args.param, limits, overlap.ALIASES)
    except GridError as err:
        raise ConfigError("command line", "--param", str(err).removeprefix("--param ")) from err
    for name in overlap.INTEGER & set(varied):
        bad = [v[name] for v in variants if v[name] != int(v[name])]
        if bad:
            raise ConfigError(
                "command line",
                "--param",
                f"{name} must be whole numbers (UDS record), got {bad[0]:g}",
            )
    lo, hi = "sync_time_min_ms", "sync_time_max_ms"
    d_lo, d_hi = overlap.PARAMS[lo][0], overlap.PARAMS[hi][0]
    bad_v = next((v for v in variants if v.get(lo, d_lo) > v.get(hi, d_hi)), None)
    if bad_v is not None:
        raise ConfigError("command line", "--param", f"{lo} above {hi} in a variant: {bad_v}")
    frm, _, to = args.shift.partition("-")
    gears = params.train.gears
    for g in (frm, to):
        if g != "R" and not (g.isdigit() and 1 <= int(g) <= 9):
            raise ConfigError(
                "command line", "--shift", f"gear {g!r} has no gear byte in routine 0x0201 (1-9, R)"
            )
    if frm not in gears or to not in gears:
        raise ConfigError(
            "command line", "--shift", f"unknown gear in {args.shift!r}; gears: {', '.join(gears)}"
        )
    off = set(gears[frm].elements) - set(gears[to].elements)
    on = set(gears[to].elements) - set(gears[frm].elements)
    if len(off) != 1 or len(on) != 1:
        raise ConfigError("command line", "--shift", f"{args.shift} is not a single-swap shift")
    if not 1 <= args.workers <= 256:
        raise ConfigError("command line", "--workers", f"must be 1..256, got {args.workers}")
    if args.dask is not None and args.dask != "local":
        from urllib.parse import urlparse

        u = urlparse(args.dask)
        try:
            port = u.port
        except ValueError:
            port = None
        if u.scheme not in ("tcp", "tls") or not u.hostname or port is None:
            raise ConfigError(
                "command line",
                "--dask",
                f"'local' or a scheduler address tcp://HOST:PORT, got {args.dask!r}",
            )
    if args.chunk is not None and args.chunk < 1:
        raise ConfigError("command line", "--chunk", f"must be >= 1, got {args.chunk}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".bench-server-write-test"  # fail now, not after the sweep
        probe.write_text("")
        probe.unlink()
        for name in ("results.csv", "summary.json", "sweep.png", "traces.png"):
            if (out / name).is_dir():
                raise IsADirectoryError(f"{out / name} is a directory")
    except OSError as err:
        raise ConfigError("command line", "--out", f"cannot write into {out}: {err}") from err
    # load the compiled kernel once here: forked workers inherit it
    warm = BatchBench(params, 1)
    warm.step_all([PlantInputs((0.0,) * len(params.elements))])
    show = sys.stderr.isatty() if args.progress is None else args.progress
    from tqdm import tqdm

    bar = tqdm(total=len(variants), unit="variant", disable=not show, file=sys.stderr)
    try:
        rows, info = run_sweep(
            cfg, params, Shift(frm, to), variants,
            Plan(workers=args.workers, dask=args.dask, chunk=args.chunk),
            traces=_trace_picks(len(variants), args.traces), progress=bar.update,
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
        "procedure": args.procedure,
        "shift": f"{frm}->{to}",
        "off_going_c1": off.pop(),
        "on_coming_c2": on.pop(),
        "varied": list(varied),
        "passed": len(passed),
        "failed": len(rows) - len(passed),
        "errors": sum(1 for r in rows if r["error"]),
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
    if args.json:
        _emit(summary, True)
    else:
        print(
            f"{len(rows)} variants, {len(passed)} pass, {len(rows) - len(passed)} fail; "
            f"{info['wall_s']:.1f} s on {info['workers']} worker(s) ({info['backend']}): "
            f"{info['variants_per_s']:.1f} variants/s, {info['real_time_factor']:.0f}x real time"
        )
        print(f"results: {out / 'results.csv'}")
    return 0


def _common(p: argparse.ArgumentParser, config: bool = True, out: bool = True) -> None:
    if config:
        p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    if out:
        p.add_argument("--out", metavar="DIR", help="write PNG figures into DIR")


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``bench-server``."""
    parser = argparse.ArgumentParser(
        prog="bench-server",
        description="Virtual end-of-line test bench for a 9-speed automatic transmission.",
    )
    parser.add_argument("--version", action="version", version=f"bench-server {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    chk = sub.add_parser("check-config", help="validate a configuration file")
    chk.add_argument("file", metavar="FILE")
    chk.add_argument("--print", action="store_true", help="print the resolved configuration")
    chk.set_defaults(func=_cmd_check)

    run = sub.add_parser("run", help="run the bench server (fixed cycle, telemetry, control)")
    run.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    run.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    run.add_argument("--timing-log", metavar="FILE", help="per-cycle timing log")
    run.add_argument("--fifo", type=int, metavar="PRIO", help="SCHED_FIFO priority (1-99)")
    run.add_argument("--cpus", type=_cpus, metavar="LIST", help="pin to CPUs, e.g. 1 or 0,1")
    run.add_argument("--mlock", action="store_const", const=True, help="mlockall")
    run.add_argument("--timer-slack-ns", type=int, metavar="NS", help="timer slack, e.g. 1")
    run.add_argument("--spin-margin-us", type=float, metavar="US", help="spin before deadlines")
    run.add_argument("--dma-latency", action="store_const", const=True, help="cpu_dma_latency 0")
    run.add_argument("--loop", choices=["uvloop", "asyncio"], help="event loop")
    run.add_argument("--telemetry", metavar="ENDPOINT", help="ZeroMQ PUB bind address")
    run.add_argument("--control", metavar="ENDPOINT", help="ZeroMQ REP bind address")
    run.add_argument("--socketcand-port", type=int, metavar="PORT", help="socketcand TCP port")
    run.add_argument("--can-interface", metavar="NAME", help="python-can interface")
    run.add_argument("--can-channel", metavar="NAME", help="python-can channel, e.g. vcan0")
    run.add_argument("--modbus-port", type=int, metavar="PORT", help="Modbus/TCP port; 0 = any")
    run.add_argument("--no-modbus", action="store_const", const=False, help="no Modbus server")
    run.add_argument("--opcua-endpoint", metavar="URL", help="OPC UA endpoint URL")
    run.add_argument("--no-opcua", action="store_const", const=False, help="no OPC UA server")
    run.add_argument("--record", metavar="DIR", help="record plant.mf4, can.blf, can.asc, timing")
    run.set_defaults(func=_cmd_run)

    tr = sub.add_parser("timing-report", help="statistics and figures of a timing log")
    tr.add_argument("log", metavar="LOG")
    tr.add_argument("--png", metavar="FILE", help="write histogram and time series to FILE")
    tr.add_argument("--json", action="store_true", help="print one JSON object")
    tr.set_defaults(func=_cmd_timing_report)

    exp = sub.add_parser("experiment", help="reproduce a component experiment of the paper")
    exp_sub = exp.add_subparsers(dest="experiment", required=True)
    fr = exp_sub.add_parser("friction", help="mass-spring stick-slip benchmark (Figs. 9, 10)")
    _common(fr)
    for flag, dotted, help_ in FRICTION_OPTIONS:
        fr.add_argument(flag, type=float, metavar="X", help=f"{help_} [{dotted}]")
    fr.set_defaults(func=_cmd_friction)
    fs = exp_sub.add_parser("friction-steps", help="v0+/v0- calibration by force steps (Fig. 12)")
    _common(fs)
    fs.set_defaults(func=_cmd_friction_steps)
    ac = exp_sub.add_parser("actuator", help="actuator scenarios I-III (Figs. 4, 5)")
    _common(ac)
    ac.add_argument("--p-set", type=float, default=8.0, metavar="BAR", help="target pressure")
    ac.set_defaults(func=_cmd_actuator)

    ra = exp_sub.add_parser("ratios", help="Table 2: static and dynamic ratio per gear")
    _common(ra)
    ra.set_defaults(func=_cmd_ratios)
    ov = exp_sub.add_parser("overlap-shift", help="overlapping upshift, sleep-time study (Sec. 3)")
    _common(ov)
    ov.add_argument(
        "--tau",
        type=_taus,
        default=(0.15, 0.2, 0.25, 0.3, 0.35, 0.4),
        metavar="MS,MS,...",
        help="sleep times in ms (default 150,...,400)",
    )
    ov.add_argument("--from-gear", default="3", help="gear before the shift (default 3)")
    ov.add_argument("--to-gear", default="4", help="gear after the shift (default 4)")
    ov.add_argument("--speed", type=float, default=100.0, help="output speed (rad/s)")
    ov.add_argument("--torque", type=float, default=30.0, help="input torque (N*m)")
    ov.set_defaults(func=_cmd_overlap)

    sw = sub.add_parser(
        "sweep", help="a test procedure over a parameter grid, in process, faster than real time"
    )
    sw.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    sw.add_argument(
        "--procedure", choices=["overlap-shift"], default="overlap-shift",
        help="test procedure (the automation's overlap_upshift, in process)",
    )  # fmt: skip
    sw.add_argument(
        "--param", action="append", default=[], metavar="NAME=SPEC",
        help="parameter and values: start:stop:step, a,b,c or one value; repeat for a grid. "
        "Names: tau (ms), input_torque (N*m), speed (rad/s), hold_bar, settle_s, duration_s, "
        "sync_time_min_ms, sync_time_max_ms, max_torque_dip_nm, max_torque_peak_nm",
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

    bench = sub.add_parser("bench", help="micro-benchmarks (JSON)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    comp = bench_sub.add_parser("components", help="ns per step of one actuator / friction")
    _common(comp, config=False, out=False)
    comp.add_argument("--steps", type=int, default=100_000, help="steps per run")
    comp.add_argument("--repeat", type=int, default=7, help="runs (median reported)")
    comp.set_defaults(func=_cmd_bench_components)
    pl = bench_sub.add_parser("plant", help="real-time factor of the full bench plant")
    _common(pl, config=True, out=False)
    pl.add_argument("--seconds", type=float, default=10.0, help="simulated time (s)")
    pl.add_argument("--batch", type=int, default=8, help="benches in the batch run")
    pl.set_defaults(func=_cmd_bench_plant)
    sb = bench_sub.add_parser(
        "sweep", help="sweep throughput: 1000 overlap-shift variants on 1 and 2 workers"
    )
    _common(sb, config=True, out=False)
    sb.add_argument("--variants", type=int, default=1000, help="variants (3 s simulated each)")
    sb.add_argument("--workers", default="1,2", metavar="N,M", help="worker counts to compare")
    sb.add_argument("--dask", metavar="local|tcp://HOST:PORT", help="run on Dask instead")
    sb.set_defaults(func=_cmd_bench_sweep)
    tb = bench_sub.add_parser("timing", help="server cycle latency vs cyclictest, same run")
    _common(tb, config=True, out=False)
    tb.add_argument("--seconds", type=float, default=60.0, help="run length (s)")
    tb.add_argument(
        "--sched", choices=["other", "fifo", "both"], default="other", help="scheduling class"
    )
    tb.set_defaults(func=_cmd_bench_timing)
    cb = bench_sub.add_parser(
        "can", help="UDS latency, TX jitter, frame rate (virtual, socketcand)"
    )
    _common(cb, config=False, out=False)
    cb.add_argument("--requests", type=int, default=500, help="UDS requests per kind")
    cb.add_argument("--flood-s", type=float, default=1.0, help="seconds per flood rate")
    cb.set_defaults(func=_cmd_bench_can)
    mb = bench_sub.add_parser(
        "modbus", help="Modbus/TCP request latency under polling load, cycle overruns vs idle"
    )
    _common(mb, config=False, out=False)
    mb.add_argument("--seconds", type=float, default=30.0, help="length of each phase (s)")
    mb.add_argument("--clients", type=int, default=10, help="polling clients")
    mb.add_argument("--rate-hz", type=float, default=100.0, help="requests per client and s")
    mb.set_defaults(func=_cmd_bench_modbus)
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
