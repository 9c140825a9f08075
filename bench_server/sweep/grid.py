"""Parameter grids of a sweep: ``--param NAME=SPEC`` options -> the list of variants.

A ``SPEC`` is ``start:stop:step`` (both ends included when the step lands on ``stop``),
``a,b,c`` or a single value.  Several parameters span their Cartesian product, the first
one varying slowest.  Names are checked against the procedure's parameters (aliases such as
``tau`` for ``tau_ms`` allowed).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

#: more variants than this is a typo, not a study
MAX_VARIANTS = 1_000_000


class GridError(BenchValueError):
    """A ``--param`` option that cannot be used; the message names it and why."""


def _number(text: str, option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise GridError(f"--param {option}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise GridError(f"--param {option}: {text!r} is not finite")
    return v


def parse_values(spec: str, option: str) -> tuple[float, ...]:
    """Values of one ``SPEC`` (see the module docstring).

    :raises GridError: naming the option and the reason.
    """
    spec = spec.strip()
    if not spec:
        raise GridError(f"--param {option}: no values")
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise GridError(f"--param {option}: a range is start:stop:step, got {spec!r}")
        start, stop, step = (_number(p, option) for p in parts)
        if step <= 0:
            raise GridError(f"--param {option}: step must be > 0, got {step:g}")
        if stop < start:
            raise GridError(f"--param {option}: stop {stop:g} is below start {start:g}")
        span = (stop - start) / step
        if not math.isfinite(span) or span >= MAX_VARIANTS:
            raise GridError(f"--param {option}: more than {MAX_VARIANTS} values")
        n = math.floor(span + 1e-9) + 1
        if n > MAX_VARIANTS:
            raise GridError(f"--param {option}: {n} values (at most {MAX_VARIANTS})")
        # computed from the index, not accumulated: 150 + 25 * 10 is 400, not 399.99999
        return tuple(round(start + i * step, 12) for i in range(n))
    vals = tuple(_number(p, option) for p in spec.split(","))
    if len(set(vals)) != len(vals):
        raise GridError(f"--param {option}: repeated values in {spec!r}")
    return vals


def parse_grid(
    options: Sequence[str],
    names: Mapping[str, tuple[float, float]],
    aliases: Mapping[str, str],
) -> tuple[tuple[str, ...], list[dict[str, float]]]:
    """Parse ``--param`` options into (varied names, variants).

    :param names: parameter name -> allowed (low, high) range.
    :param aliases: short name -> parameter name.
    :return: the names given (in order) and one dict per variant with those names.
    :raises GridError: unknown or repeated name, bad spec, value out of range, too many.
    """
    axes: list[tuple[str, tuple[float, ...]]] = []
    for opt in options:
        name, sep, spec = opt.partition("=")
        name = name.strip()
        if not sep or not name:
            raise GridError(f"--param {opt!r}: expected NAME=SPEC, e.g. tau=150:400:10")
        full = aliases.get(name, name)
        if full not in names:
            known = sorted({*names, *aliases})
            raise GridError(
                f"--param {opt!r}: unknown parameter {name!r}; known: {', '.join(known)}"
            )
        if any(full == a for a, _ in axes):
            raise GridError(f"--param {opt!r}: {full} given twice")
        vals = parse_values(spec, opt)
        lo, hi = names[full]
        bad = [v for v in vals if not lo <= v <= hi]
        if bad:
            raise GridError(f"--param {opt!r}: {bad[0]:g} outside [{lo:g}, {hi:g}]")
        axes.append((full, vals))
    total = math.prod(len(v) for _, v in axes)
    if total > MAX_VARIANTS:
        raise GridError(f"--param: {total} variants (at most {MAX_VARIANTS})")
    keys = tuple(a for a, _ in axes)
    variants = [
        dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(v for _, v in axes))
    ]
    return keys, variants
