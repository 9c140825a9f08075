"""``bench-server bench ...``: the micro-benchmarks (JSON)."""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

from bench_server.cli.common import _emit, common, plant_params
from bench_server.config.loader import load_config
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    import argparse


def _cmd_bench_components(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import components

    if args.steps <= 0 or args.repeat <= 0:
        raise ConfigError("command line", "--steps/--repeat", "must be positive integers")
    _emit(components.run(steps=args.steps, repeat=args.repeat), args.json)
    return 0


def _cmd_bench_plant(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import plant

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)) or args.batch < 1:
        raise ConfigError("command line", "--seconds/--batch", "must be positive")
    _emit(plant.run(plant_params(args), args.seconds, args.batch), args.json)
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


def _cmd_bench_timing(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import timing, timing_alone
    from bench_server.config.plant import load_bench_params

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)):
        raise ConfigError("command line", "--seconds", "must be positive")
    if args.alone and (args.load != "none" or args.config):
        raise ConfigError("command line", "--alone", "runs the defaults, no --load, no --config")
    scheds = ["other", "fifo"] if args.sched == "both" else [args.sched]
    layouts = ["split", "single"] if args.processes == "both" else [args.processes]
    if args.alone:
        runs = [timing_alone.run(args.seconds, s, p) for p in layouts for s in scheds]
    else:
        cfg = load_config(args.config)
        params = load_bench_params(cfg, args.config)
        runs = [
            timing.run(cfg, params, args.seconds, s, timing.Setup(args.load, p))
            for p in layouts
            for s in scheds
        ]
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
    runs = [
        modbus_bench.run(args.seconds, args.clients, args.rate_hz, p)
        for p in (("split", "single") if args.processes == "both" else (args.processes,))
    ]
    _emit(runs[0] if len(runs) == 1 else {"runs": runs}, args.json)
    return 0


def _cmd_bench_doip(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import doip_bench

    if args.requests < 1:
        raise ConfigError("command line", "--requests", "must be positive")
    runs = [
        doip_bench.run(args.requests, p)
        for p in (("split", "single") if args.processes == "both" else (args.processes,))
    ]
    _emit(runs[0] if len(runs) == 1 else {"runs": runs}, args.json)
    return 0


def _cmd_bench_s7(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import s7_bench

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)) or args.clients < 1:
        raise ConfigError("command line", "--seconds/--clients", "must be positive")
    if not (0.0 < args.rate_hz <= 1000.0):
        raise ConfigError("command line", "--rate-hz", "must be in (0, 1000]")
    _emit(s7_bench.run(args.seconds, args.clients, args.rate_hz), args.json)
    return 0


def _cmd_bench_hmi(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import hmi_bench

    if not (args.seconds > 0.0 and math.isfinite(args.seconds)) or args.browsers < 1:
        raise ConfigError("command line", "--seconds/--browsers", "must be positive")
    if not 1 <= args.fifo <= 99:
        raise ConfigError("command line", "--fifo", "must be in 1..99")
    fifo = {"other": (None,), "fifo": (args.fifo,), "both": (None, args.fifo)}[args.sched]
    runs = [hmi_bench.run(args.seconds, args.browsers, f, args.page) for f in fifo]
    _emit(runs[0] if len(runs) == 1 else {"runs": runs}, args.json)
    ok = all("error" not in r and r.get("server_exit_code") == 0 for r in runs)
    return 0 if ok else 1


def _cmd_bench_faults(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import faults_bench

    if args.requests < 2000 or not (args.can_s > 0.0 and math.isfinite(args.can_s)):
        raise ConfigError("command line", "--requests/--can-s", "need >= 2000 and > 0")
    _emit(faults_bench.run(args.requests, args.can_s), args.json)
    return 0


def _cmd_bench_can_encode(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import can_encode

    if args.cycles < 1 or args.repeat < 1:
        raise ConfigError("command line", "--cycles/--repeat", "must be positive integers")
    _emit(can_encode.run(args.cycles, args.repeat), args.json)
    return 0


def _cmd_bench_soak(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import soak

    if not (args.minutes > 0.0 and math.isfinite(args.minutes)) or args.clients < 0:
        raise ConfigError("command line", "--minutes/--clients", "must be positive")
    if not (0.0 < args.rate_hz <= 1000.0) or not (1 <= args.registers <= 125):
        raise ConfigError("command line", "--rate-hz/--registers", "need (0, 1000] and 1..125")
    if args.log_max_bytes < 4096 or args.log_keep < 0:
        raise ConfigError("command line", "--log-max-bytes/--log-keep", "need >= 4096 and >= 0")
    res = soak.run(
        args.minutes, args.clients, args.rate_hz, args.registers, args.log_max_bytes,
        args.log_keep,
    )  # fmt: skip
    _emit(res, args.json)
    return 0 if "error" not in res and res.get("server_exit_code") == 0 else 1


def _cmd_bench_fit(args: argparse.Namespace) -> int:
    from bench_server.benchmarks import fit_bench
    from bench_server.fit import SEED

    seed = SEED if args.seed is None else args.seed
    _emit(fit_bench.run(seed, args.workers, args.out), args.json)
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bench`` and its sub-commands."""
    bench = sub.add_parser("bench", help="micro-benchmarks (JSON)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    comp = bench_sub.add_parser("components", help="ns per step of one actuator / friction")
    common(comp, config=False, out=False)
    comp.add_argument("--steps", type=int, default=100_000, help="steps per run")
    comp.add_argument("--repeat", type=int, default=7, help="runs (median reported)")
    comp.set_defaults(func=_cmd_bench_components)
    pl = bench_sub.add_parser("plant", help="real-time factor of the full bench plant")
    common(pl, config=True, out=False)
    pl.add_argument("--seconds", type=float, default=10.0, help="simulated time (s)")
    pl.add_argument("--batch", type=int, default=8, help="benches in the batch run")
    pl.set_defaults(func=_cmd_bench_plant)
    sb = bench_sub.add_parser(
        "sweep", help="sweep throughput: 1000 overlap-shift variants on 1 and 2 workers"
    )
    common(sb, config=True, out=False)
    sb.add_argument("--variants", type=int, default=1000, help="variants (3 s simulated each)")
    sb.add_argument("--workers", default="1,2", metavar="N,M", help="worker counts to compare")
    sb.add_argument("--dask", metavar="local|tcp://HOST:PORT", help="run on Dask instead")
    sb.set_defaults(func=_cmd_bench_sweep)
    tb = bench_sub.add_parser("timing", help="server cycle latency vs cyclictest, same run")
    common(tb, config=True, out=False)
    tb.add_argument("--seconds", type=float, default=60.0, help="run length (s)")
    tb.add_argument(
        "--sched", choices=["other", "fifo", "both"], default="other", help="scheduling class"
    )
    tb.add_argument(
        "--load", choices=["none", "full"], default="none",
        help="clients during the run: none (telemetry only) or full (Modbus, OPC UA, UDS too)",
    )  # fmt: skip
    tb.add_argument(
        "--processes", choices=["split", "single", "both"], default="split",
        help="runtime.processes: the cycle in its own process, or all on one loop",
    )  # fmt: skip
    tb.add_argument(
        "--alone", action="store_true",
        help="bench-server run alone with its defaults, then cyclictest alone",
    )  # fmt: skip
    tb.set_defaults(func=_cmd_bench_timing)
    cb = bench_sub.add_parser(
        "can", help="UDS latency, TX jitter, frame rate (virtual, socketcand)"
    )
    common(cb, config=False, out=False)
    cb.add_argument("--requests", type=int, default=500, help="UDS requests per kind")
    cb.add_argument("--flood-s", type=float, default=1.0, help="seconds per flood rate")
    cb.set_defaults(func=_cmd_bench_can)
    mb = bench_sub.add_parser(
        "modbus", help="Modbus/TCP request latency under polling load, cycle overruns vs idle"
    )
    common(mb, config=False, out=False)
    mb.add_argument("--seconds", type=float, default=30.0, help="length of each phase (s)")
    mb.add_argument("--clients", type=int, default=10, help="polling clients")
    mb.add_argument("--rate-hz", type=float, default=100.0, help="requests per client and s")
    mb.add_argument(
        "--processes", choices=["split", "single", "both"], default="split",
        help="the server's runtime.processes (both: one run each)",
    )  # fmt: skip
    mb.set_defaults(func=_cmd_bench_modbus)
    db = bench_sub.add_parser(
        "doip", help="UDS latency over DoIP next to CAN's (socketcand), one server, interleaved"
    )
    common(db, config=False, out=False)
    db.add_argument("--requests", type=int, default=500, help="requests per kind and transport")
    db.add_argument(
        "--processes", choices=["split", "single", "both"], default="split",
        help="the server's runtime.processes (both: one run each)",
    )  # fmt: skip
    db.set_defaults(func=_cmd_bench_doip)
    sb = bench_sub.add_parser(
        "s7", help="S7 read latency next to a plain python-snap7 server, cycle overruns vs idle"
    )
    common(sb, config=False, out=False)
    sb.add_argument("--seconds", type=float, default=30.0, help="length of each phase (s)")
    sb.add_argument("--clients", type=int, default=10, help="polling clients")
    sb.add_argument("--rate-hz", type=float, default=100.0, help="requests per client and s")
    sb.set_defaults(func=_cmd_bench_s7)
    hb = bench_sub.add_parser(
        "hmi", help="the cycle's wake latency and server CPU with headless browsers on the HMI"
    )
    common(hb, config=False, out=False)
    hb.add_argument("--seconds", type=float, default=30.0, help="length of each phase (s)")
    hb.add_argument("--browsers", type=int, default=3, help="headless chromium processes")
    hb.add_argument(
        "--sched", choices=["other", "fifo", "both"], default="other",
        help="the cycle's scheduling class (fifo: run --fifo PRIO; both: one run each)",
    )  # fmt: skip
    hb.add_argument("--fifo", type=int, default=80, help="the SCHED_FIFO priority (1-99)")
    hb.add_argument(
        "--page", choices=["overview", "timing", "control", "shift"], default="overview",
        help="the page the browsers show",
    )  # fmt: skip
    hb.set_defaults(func=_cmd_bench_hmi)
    fb = bench_sub.add_parser(
        "fit", help="calibration on synthetic recordings: recovered parameters, wall time"
    )
    common(fb, config=False, out=False)
    fb.add_argument("--seed", type=int, default=None, help="the recordings' seed (20261225)")
    fb.add_argument("--workers", type=int, default=2, help="local worker processes")
    fb.add_argument("--out", metavar="DIR", help="keep the recordings and the result in DIR")
    fb.set_defaults(func=_cmd_bench_fit)
    fb = bench_sub.add_parser(
        "faults", help="each communication impairment set on a live server, measured by clients"
    )
    common(fb, config=False, out=False)
    fb.add_argument("--requests", type=int, default=2000, help="Modbus requests of the loss phase")
    fb.add_argument("--can-s", type=float, default=8.0, help="seconds of each CAN phase")
    fb.set_defaults(func=_cmd_bench_faults)
    ce = bench_sub.add_parser("can-encode", help="us per CanMatrix.due(): compiled vs cantools")
    common(ce, config=False, out=False)
    ce.add_argument("--cycles", type=int, default=2000, help="due() calls per run (10 ms apart)")
    ce.add_argument("--repeat", type=int, default=7, help="runs (median reported)")
    ce.set_defaults(func=_cmd_bench_can_encode)

    sk = bench_sub.add_parser(
        "soak", help="server RSS over a long run under Modbus polling; timing log rotation"
    )
    common(sk, config=False, out=False)
    sk.add_argument("--minutes", type=float, default=10.0, help="run length (min)")
    sk.add_argument("--clients", type=int, default=5, help="Modbus/TCP polling clients")
    sk.add_argument("--rate-hz", type=float, default=100.0, help="requests per client and s")
    sk.add_argument("--registers", type=int, default=10, help="input registers per request")
    sk.add_argument(
        "--log-max-bytes", type=int, default=2 * 1024 * 1024, help="runtime.timing_log_max_bytes"
    )
    sk.add_argument("--log-keep", type=int, default=2, help="runtime.timing_log_keep")
    sk.set_defaults(func=_cmd_bench_soak)
