"""``bench-server fit``: calibrate the plant's parameters to recorded bench runs.

``bench-server fit SPEC.toml`` fits the spec's parameters to its recordings;
``bench-server fit --synthetic`` first makes the synthetic recordings of
:mod:`bench_server.fit.synthetic` (into ``--out``, default ``fit-synthetic``) and fits them.
Ctrl-C or SIGTERM ends the fit with its best candidate so far, written like a finished one
(exit code 130).  The run itself is :func:`run_fit`, shared with ``bench fit``.
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.cli.common import _emit, _finite
from bench_server.core.errors import BenchError, ConfigError

if TYPE_CHECKING:
    import argparse
    from types import FrameType


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run_fit(
    spec_path: Path, out: Path | None, workers: int, dask: str | None, quiet: bool = False
) -> tuple[dict[str, Any], Any]:
    """Fit ``spec_path``; write ``out`` (if given); return ``(result, problem)``.

    :raises ConfigError: for a bad spec, recording or parameter (file, field, reason).
    """
    from bench_server.fit import report
    from bench_server.fit.pool import Pool
    from bench_server.fit.problem import CandidateError, build, stages
    from bench_server.fit.solve import Fit
    from bench_server.fit.spec import load_spec

    spec = load_spec(spec_path)
    problem = build(spec, spec_path)
    order = stages(spec, spec_path, problem)
    old = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with Pool(problem, workers, dask) as pool:
            fit = Fit(problem, pool, spec.solver, order)
            if not quiet:
                fit.progress = lambda f: print(
                    f"\rfit: {f.evaluations} evaluations, best cost {f.best.cost:.6g}",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
            try:
                result = fit.run()
            except CandidateError as err:
                raise ConfigError(
                    str(spec_path),
                    "parameters",
                    f"a candidate left the valid configurations: {err}; narrow the bounds",
                ) from None
    finally:
        signal.signal(signal.SIGTERM, old)
        if not quiet:
            print(file=sys.stderr)
    result["spec"] = str(spec_path)
    if out is not None:
        header = f"# written by bench-server fit {spec_path}: {', '.join(problem.labels)}\n"
        files = [report.write_config(problem, fit.x, out, header)]
        assert fit.first is not None
        files += report.overlays(problem, fit.first.sims, fit.best.sims, out)
        result["files"] = [str(f) for f in files] + [str(out / "fit.json")]
        (out / "fit.json").write_text(
            json.dumps(_finite(result), indent=2) + "\n", encoding="utf-8"
        )
    result["_fit"] = fit
    return result, problem


def _cmd_fit(args: argparse.Namespace) -> int:
    from bench_server.fit import report, synthetic

    out = Path(args.out) if args.out is not None else None
    if args.synthetic:
        if args.spec is not None:
            raise ConfigError("command line", "--synthetic", "takes no SPEC: it writes its own")
        out = out or Path("fit-synthetic")
        truth = synthetic.make(out, args.seed)
        spec = out / "spec.toml"
    elif args.spec is None:
        raise ConfigError("command line", "SPEC", "give a spec file, or --synthetic")
    else:
        spec = Path(args.spec)
    try:
        result, _ = run_fit(spec, out, args.workers, args.dask, quiet=args.json)
    except BenchError as err:
        if isinstance(err, ConfigError):
            raise
        print(f"bench-server: fit: {err}", file=sys.stderr)
        return 1
    result.pop("_fit")
    if args.synthetic:
        for name, v in result["parameters"].items():
            v["true"] = truth["parameters"][name]
    if args.json:
        _emit(result, True)
    else:
        print(report.table(result))
        if out is not None:
            print(f"wrote {', '.join(result['files'])}")
    return 130 if result["interrupted"] else 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``fit``."""
    p = sub.add_parser("fit", help="calibrate the plant's parameters to recorded runs")
    p.add_argument("spec", nargs="?", metavar="SPEC.toml", help="recordings, parameters, solver")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--out", metavar="DIR", help="write fit.json, fitted.toml (run --config), overlay-*.png"
    )
    p.add_argument("--workers", type=int, default=1, metavar="N", help="local worker processes")
    p.add_argument("--dask", metavar="local|tcp://HOST:PORT", help="evaluate on Dask instead")
    p.add_argument(
        "--synthetic",
        action="store_true",
        help="make synthetic recordings with the bench itself, then fit them",
    )
    from bench_server.fit import SEED

    p.add_argument("--seed", type=int, default=SEED, help=f"--synthetic's seed ({SEED})")
    p.set_defaults(func=_cmd_fit)
