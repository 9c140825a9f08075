"""A sweep's outputs: ``results.csv``, ``summary.json``, ``sweep.png`` and ``traces.png``.

``sweep.png`` plots the figures of merit over the first varied parameter (one line per value
of the second, if any; at most 8): synchronisation time, output-torque dip and peak with
their limits, the off-going element's tie-up time with its limit, and the friction work of C1
and C2 -- the tau study of paper section 3.
``traces.png`` shows the traced variants over time like paper Figs. 14 and 15: C1/C2
pressures, input speed, output torque, C1/C2 torques.
"""

from __future__ import annotations

import csv
import json
from typing import TYPE_CHECKING, Any

from bench_server.sweep.shift_params import COLUMNS, COMM_COLUMNS

if TYPE_CHECKING:
    from pathlib import Path

MAX_SERIES = 8


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    """One line per variant, the :data:`COLUMNS` (empty cell = no value).

    Defect factor parameters (``slow_fill.K27``) get a column each after ``variant``, then
    the :data:`COMM_COLUMNS` if the rows have them (timed procedure, communication factors).
    """
    keys = {k for r in rows for k in r}
    extra = sorted(keys - {*COLUMNS, *COMM_COLUMNS, "trace"})  # defect factors
    comm = [c for c in COMM_COLUMNS if c in keys]
    cols = (COLUMNS[0], *extra, *comm, *COLUMNS[1:])
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r[c] for c in cols])
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    """Read the rows of a results file (strings, as written)."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def write_summary(summary: dict[str, Any], path: Path) -> Path:
    """Write the ``--json`` document next to the results."""
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


def _series(rows: list[dict[str, Any]], varied: tuple[str, ...]) -> list[tuple[str, list[Any]]]:
    if len(varied) < 2:
        return [("", rows)]
    key = varied[1]
    groups: dict[float, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(float(r[key]), []).append(r)
    vals = sorted(groups)
    if len(vals) > MAX_SERIES:  # evenly spread subset
        step = (len(vals) - 1) / (MAX_SERIES - 1)
        vals = [vals[round(i * step)] for i in range(MAX_SERIES)]
    return [(f"{key} = {v:g}", groups[v]) for v in vals]


def figures(rows: list[dict[str, Any]], varied: tuple[str, ...], out: Path) -> list[Path]:
    """Write ``sweep.png`` (and ``traces.png`` if traces were kept); return the paths."""
    from bench_server.experiments.figures import _figure, _save

    x = varied[0] if varied else "tau_ms"
    fig = _figure(2, 2, (12.0, 8.0))
    ax_s, ax_d, ax_e, ax_v = fig.axes
    for label, grp in _series(rows, varied):
        grp = sorted(grp, key=lambda r: float(r[x]))
        xs = [float(r[x]) for r in grp]

        def col(name: str, g: list[dict[str, Any]] = grp) -> list[float]:
            return [float("nan") if r[name] is None else float(r[name]) for r in g]

        (ln,) = ax_s.plot(xs, col("sync_time_ms"), ".-", label=label or None)
        c = ln.get_color()
        ax_s.plot(xs, col("tie_up_ms"), "x--", color=c, label=f"tie-up {label}".strip())
        ax_d.plot(xs, col("torque_dip_nm"), ".-", color=c, label=f"dip {label}".strip())
        ax_d.plot(xs, col("torque_peak_nm"), "x--", color=c, label=f"peak {label}".strip())
        ax_e.plot(xs, col("energy_c1_j"), ".-", color=c, label=f"C1 {label}".strip())
        ax_e.plot(xs, col("energy_c2_j"), "x--", color=c, label=f"C2 {label}".strip())
        ax_v.plot(xs, [1.0 if r["verdict"] == "pass" else 0.0 for r in grp], ".-", color=c)
    r0 = rows[0]
    for lim in ("sync_time_min_ms", "sync_time_max_ms", "max_tie_up_ms"):
        ax_s.axhline(float(r0[lim]), color="grey", lw=0.8, ls=":")
    for lim in ("max_torque_dip_nm", "max_torque_peak_nm"):
        ax_d.axhline(float(r0[lim]), color="grey", lw=0.8, ls=":")
    ax_s.set_title("sync time (solid), C1 tie-up time (dashed); limits dotted")
    ax_s.set_ylabel("t / ms")
    ax_d.set_title("output torque dip (solid) and peak (dashed) vs before")
    ax_d.set_ylabel("T / (N m)")
    ax_e.set_title("friction work during the shift: C1 (solid), C2 (dashed)")
    ax_e.set_ylabel("E / J")
    ax_e.set_yscale("symlog", linthresh=1.0)
    ax_v.set_title("verdict (1 = pass)")
    ax_v.set_ylim(-0.1, 1.1)
    for ax in fig.axes:
        ax.set_xlabel(x)
    if len(varied) > 1:
        ax_s.legend(fontsize=8)
    paths = [_save(fig, out, "sweep.png")]
    traced = [r for r in rows if r.get("trace")]
    if traced:
        fig = _figure(2, 2, (12.0, 8.0))
        ax_p, ax_w, ax_to, ax_el = fig.axes
        for r in traced:
            tr = list(zip(*r["trace"], strict=True))
            label = ", ".join(f"{k} {float(r[k]):g}" for k in varied) or f"variant {r['variant']}"
            (ln,) = ax_p.plot(tr[0], tr[2], label=label)
            ax_p.plot(tr[0], tr[1], "--", color=ln.get_color())
            ax_w.plot(tr[0], tr[4], color=ln.get_color())
            ax_to.plot(tr[0], tr[3], color=ln.get_color())
            ax_el.plot(tr[0], tr[6], color=ln.get_color())
            ax_el.plot(tr[0], tr[5], "--", color=ln.get_color())
        ax_p.set_title("pressures: C2 (solid), C1 (dashed)  [paper Fig. 14]")
        ax_p.set_ylabel("p / bar")
        ax_w.set_title("input speed  [Fig. 15]")
        ax_w.set_ylabel("w_in / (rad/s)")
        ax_to.set_title("output torque T_out  [Fig. 15]")
        ax_to.set_ylabel("T / (N m)")
        ax_el.set_title("element torques: C2 (solid), C1 (dashed)")
        ax_el.set_ylabel("T / (N m)")
        for ax in fig.axes:
            ax.set_xlabel("t after routine start (C2 command) / s")
        ax_p.legend(fontsize=8)
        paths.append(_save(fig, out, "traces.png"))
    return paths
