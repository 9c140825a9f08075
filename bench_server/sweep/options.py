"""A sweep's options checked before anything runs: grid, shift, plan, output folder, traces.

Each check raises :class:`OptionError` naming the option and the reason; the CLI prints it on
one line and exits with code 2.  The checks are the sweep's, not the command line's: a caller
that builds a sweep in Python gets the same refusals.
"""

from __future__ import annotations

from typing import TYPE_CHECKING
from urllib.parse import urlparse

from bench_server.core.errors import BenchError
from bench_server.sweep import comm, shift_params
from bench_server.sweep.batch import Shift
from bench_server.sweep.grid import GridError, parse_grid
from bench_server.sweep.run import Plan

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path

    from bench_server.plant.bench import BenchParams

#: the files a sweep writes into its output folder
OUTPUTS = ("results.csv", "summary.json", "sweep.png", "traces.png")
#: worker processes at most
MAX_WORKERS = 256


class OptionError(BenchError, ValueError):
    """A sweep option that cannot be used.

    :param option: the option, e.g. ``--shift``.
    :param reason: why, with the value given.
    """

    def __init__(self, option: str, reason: str) -> None:
        super().__init__(f"{option}: {reason}")
        self.option = option
        self.reason = reason


def variants(
    specs: Sequence[str], params: BenchParams, procedure: str = "routine"
) -> tuple[tuple[str, ...], list[dict[str, float]]]:
    """Return the grid of ``--param NAME=SPEC`` options: (varied names, one dict per variant).

    Names are the overlap-shift procedure's parameters, the defect factors of the bench's
    shift elements and the communication factors (:data:`bench_server.sweep.comm.FACTORS`);
    whole-number parameters must be whole, no variant may have ``sync_time_min_ms`` above
    ``sync_time_max_ms``; CAN loss needs the timed procedure (the routine sends no command
    frames), UDS loss the routine (the timed procedure sends no UDS request).

    :raises OptionError: for ``--param``.
    """
    from bench_server.plant.defects import KINDS, SENSOR_KINDS

    limits = {k: (lo, hi) for k, (_d, lo, hi) in shift_params.PARAMS.items()}
    element_kinds = {k: f for k, f in KINDS.items() if k not in SENSOR_KINDS}
    limits |= shift_params.defect_params(element_kinds, params.train.element_names)
    limits |= {k: (lo, hi) for k, (_d, lo, hi) in comm.FACTORS.items()}
    try:
        varied, grid = parse_grid(specs, limits, shift_params.ALIASES)
    except GridError as err:
        raise OptionError("--param", str(err).removeprefix("--param ")) from err
    for name in (shift_params.INTEGER | comm.INTEGER) & set(varied):
        bad = [v[name] for v in grid if v[name] != int(v[name])]
        if bad:
            why = "UDS record" if name in shift_params.INTEGER else "a generator's seed"
            raise OptionError("--param", f"{name} must be whole numbers ({why}), got {bad[0]:g}")
    wrong = comm.CAN_ONLY if procedure == "routine" else comm.UDS_ONLY
    for name in wrong & set(varied):
        why = (
            "the routine procedure sends no CAN command frames (use --procedure timed)"
            if procedure == "routine"
            else "the timed procedure sends no UDS request (use --procedure routine)"
        )
        raise OptionError("--param", f"{name}: {why}")
    for v in grid:
        problem = comm.burst_problem(v.get("can_loss", 0.0), v.get("can_loss_burst", 0.0))
        if problem is not None:
            raise OptionError("--param", problem)
    lo, hi = "sync_time_min_ms", "sync_time_max_ms"
    d_lo, d_hi = shift_params.PARAMS[lo][0], shift_params.PARAMS[hi][0]
    bad_v = next((v for v in grid if v.get(lo, d_lo) > v.get(hi, d_hi)), None)
    if bad_v is not None:
        raise OptionError("--param", f"{lo} above {hi} in a variant: {bad_v}")
    return varied, grid


def shift(spec: str, params: BenchParams) -> tuple[Shift, str, str]:
    """Return the ``--shift FROM-TO`` of the bench: (shift, off-going element, on-coming element).

    :raises OptionError: for ``--shift``: a gear without a gear byte in routine 0x0201, a gear
        the transmission lacks, or not exactly one element off and one on.
    """
    frm, _, to = spec.partition("-")
    gears = params.train.gears
    for g in (frm, to):
        if g != "R" and not (g.isdigit() and 1 <= int(g) <= 9):
            raise OptionError("--shift", f"gear {g!r} has no gear byte in routine 0x0201 (1-9, R)")
    if frm not in gears or to not in gears:
        raise OptionError("--shift", f"unknown gear in {spec!r}; gears: {', '.join(gears)}")
    off = set(gears[frm].elements) - set(gears[to].elements)
    on = set(gears[to].elements) - set(gears[frm].elements)
    if len(off) != 1 or len(on) != 1:
        raise OptionError("--shift", f"{spec} is not a single-swap shift")
    return Shift(frm, to), off.pop(), on.pop()


def plan(workers: int, dask: str | None, chunk: int | None) -> Plan:
    """Return the :class:`~bench_server.sweep.run.Plan` of ``--workers``, ``--dask``, ``--chunk``.

    :raises OptionError: workers outside 1..256, a Dask address that is not ``local`` or
        ``tcp://HOST:PORT`` (or ``tls://``), a chunk below 1.
    """
    if not 1 <= workers <= MAX_WORKERS:
        raise OptionError("--workers", f"must be 1..{MAX_WORKERS}, got {workers}")
    if dask is not None and dask != "local":
        u = urlparse(dask)
        try:
            port = u.port
        except ValueError:
            port = None
        if u.scheme not in ("tcp", "tls") or not u.hostname or port is None:
            raise OptionError(
                "--dask", f"'local' or a scheduler address tcp://HOST:PORT, got {dask!r}"
            )
    if chunk is not None and chunk < 1:
        raise OptionError("--chunk", f"must be >= 1, got {chunk}")
    return Plan(workers=workers, dask=dask, chunk=chunk)


def output_folder(out: Path) -> None:
    """Create ``out`` and make sure the sweep can write its files there: fail now, not after.

    :raises OptionError: for ``--out``.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".bench-server-write-test"
        probe.write_text("")
        probe.unlink()
        for name in OUTPUTS:
            if (out / name).is_dir():
                raise IsADirectoryError(f"{out / name} is a directory")
    except OSError as err:
        raise OptionError("--out", f"cannot write into {out}: {err}") from err


def trace_picks(n: int, k: int) -> frozenset[int]:
    """Which of ``n`` variants to trace for ``traces.png``: ``k`` of them, evenly spread."""
    if n == 0 or k <= 0:
        return frozenset()
    if k >= n:
        return frozenset(range(n))
    step = (n - 1) / max(1, k - 1)
    return frozenset(round(i * step) for i in range(k))
