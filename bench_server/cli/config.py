"""``bench-server check-config``: everything ``run`` would read, checked without running."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from bench_server.config.loader import load_config, source_of
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    import argparse


def _cmd_check(args: argparse.Namespace) -> int:
    from bench_server.config.faults import load_schedule
    from bench_server.config.plant import load_bench_params
    from bench_server.config.station import build_matrix, station_parts

    cfg = load_config(args.file)
    # what run would read besides the file: transmission, DBC and mapping, PLC tag map
    params = load_bench_params(cfg, args.file)
    if cfg.can.enabled:
        build_matrix(cfg, params, args.file)
    try:
        station_parts(cfg, params, None, args.file, image=True)  # tag map, defects, names
    except ConfigError as err:  # a field of the file: name the file
        if err.source != "configuration":
            raise
        raise ConfigError(source_of(err.field, args.file, {}), err.field, err.reason) from err
    load_schedule(cfg, params.train.gears, args.file)  # the communication-fault schedule
    if args.print:
        print(json.dumps(cfg.model_dump(mode="json"), indent=2))
    else:
        print(f"{args.file}: ok")
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``check-config`` to the sub-commands."""
    chk = sub.add_parser("check-config", help="validate a configuration file")
    chk.add_argument("file", metavar="FILE")
    chk.add_argument("--print", action="store_true", help="print the resolved configuration")
    chk.set_defaults(func=_cmd_check)
