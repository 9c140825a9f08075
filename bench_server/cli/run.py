"""``bench-server run`` (the real-time server) and ``bench-server timing-report``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.cli.common import Option, _emit, add_options, load, overrides
from bench_server.config.loader import source_of
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig


def _cpus(text: str) -> tuple[int, ...]:
    try:
        cpus = tuple(int(c) for c in text.split(",") if c.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"CPU list like 1 or 0,1: {err}") from err
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError("CPU list like 1 or 0,1")
    return cpus


def _us_to_s(us: float) -> float:
    return us / 1e6  # 501 us -> 0.000501 s, not 0.0005009999999999999


#: the options of ``run``, each the override of one configuration field
RUN_OPTIONS: tuple[Option, ...] = (
    Option("--duration", "runtime.duration_s", "stop after S seconds", float, "S"),
    Option("--timing-log", "runtime.timing_log", "per-cycle timing log", metavar="FILE"),
    Option("--fifo", "runtime.realtime.fifo_priority", "SCHED_FIFO priority (1-99)", int, "PRIO"),
    Option("--cpus", "runtime.realtime.cpus", "pin to CPUs, e.g. 1 or 0,1", _cpus, "LIST"),
    Option(
        "--own-cpu",
        "runtime.realtime.own_cpu",
        "without --cpus: the endpoint process keeps off the last CPU (default)",
        negatable=True,
    ),
    Option("--mlock", "runtime.realtime.mlock", "mlockall", const=True),
    Option("--timer-slack-ns", "runtime.realtime.timer_slack_ns", "timer slack, e.g. 1", int, "NS"),
    Option(
        "--spin-margin-us",
        "runtime.realtime.spin_margin_s",
        "spin before deadlines (us)",
        float,
        "US",
        convert=_us_to_s,
    ),
    Option(
        "--dma-latency",
        "runtime.realtime.cpu_dma_latency",
        "hold /dev/cpu_dma_latency at 0 while running (default where permitted)",
        negatable=True,
    ),
    Option("--loop", "runtime.realtime.event_loop", "event loop", choices=("uvloop", "asyncio")),
    Option(
        "--processes",
        "runtime.processes",
        "split: the cycle in its own process (default); single: all on one loop",
        choices=("split", "single"),
    ),
    Option(
        "--faults",
        "faults.file",
        "communication-fault schedule (TOML)",
        metavar="FILE",
        convert=lambda p: str(Path(p).absolute()),
    ),
    Option("--fault-seed", "faults.seed", "seed of the fault schedule's draws", int, "N"),
    Option("--telemetry", "telemetry.endpoint", "ZeroMQ PUB bind address", metavar="ENDPOINT"),
    Option("--control", "control.endpoint", "ZeroMQ REP bind address", metavar="ENDPOINT"),
    Option("--socketcand-port", "socketcand.port", "socketcand TCP port", int, "PORT"),
    Option("--doip-port", "doip.tcp_port", "DoIP TCP_DATA port; 0 = any", int, "PORT"),
    Option("--no-doip", "doip.enabled", "no DoIP entity", const=False),
    Option("--can-interface", "can.interface", "python-can interface", metavar="NAME"),
    Option("--can-channel", "can.channel", "python-can channel, e.g. vcan0", metavar="NAME"),
    Option("--modbus-port", "modbus.port", "Modbus/TCP port; 0 = any", int, "PORT"),
    Option("--no-modbus", "modbus.enabled", "no Modbus server", const=False),
    Option("--opcua-endpoint", "opcua.endpoint", "OPC UA endpoint URL", metavar="URL"),
    Option("--no-opcua", "opcua.enabled", "no OPC UA server", const=False),
    Option("--s7-port", "s7.port", "S7 (ISO-on-TCP) port; 0 = any", int, "PORT"),
    Option("--no-s7", "s7.enabled", "no S7 server", const=False),
    Option("--hmi-port", "hmi.port", "web HMI HTTP port; 0 = any", int, "PORT"),
    Option("--no-hmi", "hmi.enabled", "no web HMI", const=False),
    Option("--record", "record.dir", "record plant.mf4, can.blf, can.asc, timing", metavar="DIR"),
)


def _serve(
    cfg: BenchConfig, params: Any, log: str | None, config_path: str | None
) -> tuple[dict[str, Any], str | None, int]:
    """Run the server until it stops; return (summary, error or None, exit code).

    The only place that knows ``app.run_server`` and its result: adapt here when it changes.
    """
    from bench_server.app import run_server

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

    duration = cfg.runtime.duration_s

    def ready(endpoints: dict[str, str]) -> None:
        # the address: what each endpoint's description starts with
        listed = ", ".join(f"{k} {v.split(' ')[0].rstrip(',:')}" for k, v in endpoints.items())
        if "hmi" in endpoints:  # the control token, once
            print(f"bench-server: hmi {endpoints['hmi']}", file=sys.stderr)
        print(f"bench-server: ready: {listed or 'no endpoints'}", file=sys.stderr, flush=True)

    result = run_server(cfg, params, log, duration, report, config_path=config_path, ready=ready)
    return result.summary, result.error, result.exit_code


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def _cmd_run(args: argparse.Namespace) -> int:
    from bench_server.config.plant import load_bench_params

    cfg = load(args, RUN_OPTIONS)
    params = load_bench_params(cfg, args.config)
    log = cfg.runtime.timing_log
    if cfg.record.dir is not None:
        try:
            Path(cfg.record.dir).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError("option --record", "record.dir", str(err)) from err
        if args.timing_log is None:  # the whole run in one folder
            log = str(Path(cfg.record.dir) / "timing.bstl")
    try:
        s, error, exit_code = _serve(cfg, params, log, args.config)
    except ConfigError as err:  # an endpoint's field: say where its value came from
        if err.source != "configuration":
            raise
        where = source_of(err.field, args.config, overrides(args, RUN_OPTIONS))
        raise ConfigError(where, err.field, err.reason) from err
    lat = s["latency"]
    line = (
        f"bench-server: stopped after {s['cycles']} cycles ({s['duration_s']:.1f} s): "
        f"latency p50 {_fmt(lat['p50_us'])} us, p99 {_fmt(lat['p99_us'])} us, "
        f"max {_fmt(lat['max_us'])} us; overruns {s['overruns']}, skipped {s['skipped']}; "
        f"telemetry drops {s['telemetry_drops']}; log {log or 'none'}"
    )
    print(line)
    if error:
        print(f"bench-server: error: {error}", file=sys.stderr)
    return exit_code


def _cmd_timing_report(args: argparse.Namespace) -> int:
    from bench_server.runtime.timing_log import read_logs, summary

    try:
        header, recs = read_logs(args.log)  # with its rotated files, oldest first
    except (OSError, ValueError) as err:
        raise ConfigError(str(args.log), "", str(err)) from err
    result = summary(header, recs)
    if args.png:
        from bench_server.experiments.figures import timing_figure

        result["figures"] = [str(p) for p in timing_figure(header, recs, Path(args.png))]
    _emit(result, args.json)
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``run`` and ``timing-report`` to the sub-commands."""
    run = sub.add_parser("run", help="run the bench server (fixed cycle, telemetry, control)")
    run.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    add_options(run, RUN_OPTIONS)
    run.set_defaults(func=_cmd_run)

    tr = sub.add_parser("timing-report", help="statistics and figures of a timing log")
    tr.add_argument("log", metavar="LOG")
    tr.add_argument("--png", metavar="FILE", help="write histogram and time series to FILE")
    tr.add_argument("--json", action="store_true", help="print one JSON object")
    tr.set_defaults(func=_cmd_timing_report)
