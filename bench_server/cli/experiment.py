"""``bench-server experiment ...``: the component experiments of the paper."""

from __future__ import annotations

import argparse
import math

from bench_server.cli.common import (
    Option,
    _emit,
    add_options,
    common,
    load,
    plant_params,
    with_figures,
)
from bench_server.config.loader import load_config
from bench_server.core.errors import ConfigError


def _friction(flag: str, field: str, help_: str) -> Option:
    return Option(flag, field, help_, float, "X")


#: the set-up options of ``experiment friction``, each the override of one configuration field
FRICTION_OPTIONS: tuple[Option, ...] = (
    _friction("--mass", "friction_benchmark.mass_kg", "sliding mass m (kg)"),
    _friction("--spring", "friction_benchmark.spring_n_m", "spring stiffness c (N/m)"),
    _friction("--velocity", "friction_benchmark.drive_speed_m_s", "spring-end speed v_d (m/s)"),
    _friction("--f-stick", "friction_benchmark.f_stick_n", "stick (peak) friction force (N)"),
    _friction("--f-slip", "friction_benchmark.f_slip_n", "slip friction force (N)"),
    _friction("--duration", "friction_benchmark.duration_s", "simulated time (s)"),
    _friction("--tanh-v0", "friction_benchmark.tanh_v0_m_s", "tanh model speed scale v0 (m/s)"),
    _friction("--h", "solver.step_s", "explicit-Euler step (s)"),
    _friction("--k-pi", "friction.k_pi_n_s_m", "kpki PI gain K_PI (N*s/m)"),
    _friction("--ti", "friction.ti_s", "kpki integral time Ti (s)"),
    _friction("--v0-plus", "friction.v0_plus_m_s", "stick -> slip speed v0+ (m/s)"),
    _friction("--v0-minus", "friction.v0_minus_m_s", "slip -> stick speed v0- (m/s)"),
)


def _cmd_friction(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, friction

    result, traces = friction.run(load(args, FRICTION_OPTIONS))
    with_figures(args, result, lambda out: figures.friction_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_friction_steps(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, friction_steps

    result, traces = friction_steps.run(load(args))
    with_figures(args, result, lambda out: figures.friction_steps_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_actuator(args: argparse.Namespace) -> int:
    from bench_server.experiments import actuator, figures

    if not math.isfinite(args.p_set) or args.p_set <= 0.0:
        raise ConfigError(
            "option --p-set", "p_set_bar", f"must be a positive pressure, got {args.p_set}"
        )
    result, traces = actuator.run(load_config(args.config), p_set_bar=args.p_set)
    with_figures(args, result, lambda out: figures.actuator_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_ratios(args: argparse.Namespace) -> int:
    from bench_server.config.plant import load_bench_params
    from bench_server.config.sensors import sensing_params
    from bench_server.experiments import figures, ratios

    cfg = load_config(args.config)
    params = load_bench_params(cfg, args.config)
    result, traces = ratios.run(params, sensing=sensing_params(cfg, force=args.sensors))
    design = {g: v["design"] for g, v in result["gears"].items()}
    with_figures(
        args, result, lambda out: figures.ratios_figure(traces, design, params.cycle_s, out)
    )
    _emit(result, args.json)
    return 0


def _cmd_drag(args: argparse.Namespace) -> int:
    from bench_server.experiments import drag, figures

    result, curves = drag.run(plant_params(args))
    with_figures(args, result, lambda out: figures.drag_figure(curves, drag.SPEEDS, out))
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

    params = plant_params(args)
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
    with_figures(args, result, lambda out: figures.overlap_shift_figure(traces, out))
    _emit(result, args.json)
    return 0


def _cmd_park_lock(args: argparse.Namespace) -> int:
    from bench_server.experiments import figures, park_lock

    result, traces = park_lock.run(plant_params(args))  # enabled by the experiment itself
    with_figures(args, result, lambda out: figures.park_lock_figure(traces, out))
    _emit(result, args.json)
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``experiment`` and its sub-commands."""
    exp = sub.add_parser("experiment", help="reproduce a component experiment of the paper")
    exp_sub = exp.add_subparsers(dest="experiment", required=True)
    fr = exp_sub.add_parser("friction", help="mass-spring stick-slip benchmark (Figs. 9, 10)")
    common(fr)
    add_options(fr, FRICTION_OPTIONS)
    fr.set_defaults(func=_cmd_friction)
    fs = exp_sub.add_parser("friction-steps", help="v0+/v0- calibration by force steps (Fig. 12)")
    common(fs)
    fs.set_defaults(func=_cmd_friction_steps)
    ac = exp_sub.add_parser("actuator", help="actuator scenarios I-III (Figs. 4, 5)")
    common(ac)
    ac.add_argument("--p-set", type=float, default=8.0, metavar="BAR", help="target pressure")
    ac.set_defaults(func=_cmd_actuator)

    ra = exp_sub.add_parser("ratios", help="Table 2: static and dynamic ratio per gear")
    common(ra)
    ra.add_argument(
        "--sensors",
        action="store_true",
        help="also read the runs through the [sensors] sensors and encoders (even if disabled)",
    )
    ra.set_defaults(func=_cmd_ratios)
    dr = exp_sub.add_parser("drag", help="drag of open elements at 40/80 degC; drag test")
    common(dr)
    dr.set_defaults(func=_cmd_drag)
    ov = exp_sub.add_parser("overlap-shift", help="overlapping upshift, sleep-time study (Sec. 3)")
    common(ov)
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
    pl = exp_sub.add_parser(
        "park-lock", help="park lock: ratchet speed sweep, hold torque, release under load"
    )
    common(pl)
    pl.set_defaults(func=_cmd_park_lock)
