"""What a fit leaves behind: the fitted configuration, the overlay figures, the report.

``fitted.toml`` is the base configuration file with the fitted values written in (comments
are not kept); when a transmission value was fitted, ``transmission.toml`` beside it is the
base transmission file with its fitted values, and ``fitted.toml`` names it.  The files the
base names relative to itself (transmission, DBC, tag map, fault schedule) are named by
their absolute paths.  Both load with ``bench-server run --config fitted.toml`` (checked
before they are reported).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tomli_w

from bench_server.config.loader import load_config, read_toml
from bench_server.config.plant import load_bench_params, transmission_path
from bench_server.fit import paths

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from bench_server.fit.problem import Problem


#: the configuration's fields that name a file relative to it
RELATIVE = (("plant", "transmission_file"), ("can", "matrix", "dbc_file"),
            ("plc", "tag_map_file"), ("faults", "file"))  # fmt: skip


def _put_raw(raw: dict[str, Any], full: dict[str, Any], p: paths.Path) -> None:
    """Copy ``p``'s leaf (an element's whole own characteristic) from ``full`` into ``raw``."""
    keys = p.keys
    own = keys[:2] == ("friction_characteristic", "elements") and len(keys) >= 3
    depth = 3 if own else len(keys)
    node, src = raw, full
    for key in keys[:depth]:
        node = node.setdefault(key, {})
        src = src[key]
    if own:
        node.update({k: list(v) if isinstance(v, tuple) else v for k, v in src.items()})
        return
    v = src[p.leaf]
    node[p.leaf] = list(v) if isinstance(v, (list, tuple)) else v


def write_config(problem: Problem, x: NDArray[np.float64], out: Path, header: str) -> Path:
    """Write ``out/fitted.toml`` (and ``out/transmission.toml``); return the config's path."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_full, tc_full = problem.documents(x)
    cpath = problem.config_path
    raw = copy.deepcopy(read_toml(Path(cpath))) if cpath is not None else {}
    base = load_config(cpath)
    for p in problem.paths:
        if p.doc == "config":
            _put_raw(raw, cfg_full, p)
    if any(p.doc == paths.TRANSMISSION for p in problem.paths):
        traw = copy.deepcopy(read_toml(transmission_path(base, cpath)))
        for p in problem.paths:
            if p.doc == paths.TRANSMISSION:
                _put_raw(traw, tc_full, p)
        (out / "transmission.toml").write_text(header + tomli_w.dumps(traw), encoding="utf-8")
    for keys in RELATIVE:  # the files the base names, wherever fitted.toml is
        node: Any = raw
        for key in keys[:-1]:
            node = node.get(key, {}) if isinstance(node, dict) else {}
        name = node.get(keys[-1]) if isinstance(node, dict) else None
        if isinstance(name, str) and not Path(name).is_absolute() and cpath is not None:
            node[keys[-1]] = str((Path(cpath).parent / name).resolve())
    if any(p.doc == paths.TRANSMISSION for p in problem.paths):
        raw.setdefault("plant", {})["transmission_file"] = "transmission.toml"
    target = out / "fitted.toml"
    target.write_text(header + tomli_w.dumps(raw), encoding="utf-8")
    load_bench_params(load_config(target), target)  # what run --config will do
    return target


def overlays(problem: Problem, before: list[Any], after: list[Any], out: Path) -> list[Path]:
    """One PNG per recording: each residual signal measured, simulated before and after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for d, s0, s1 in zip(problem.data, before, after, strict=True):
        n = len(d.signals)
        fig, axes = plt.subplots(n, 1, figsize=(10, 2.2 * n + 0.6), sharex=True, squeeze=False)
        for k, sig in enumerate(d.signals):
            ax = axes[k, 0]
            ax.plot(d.t, d.measured[k], color="0.6", lw=0.8, label="measured")
            ax.plot(d.t, s0[k], color="tab:orange", lw=1.0, label="start values")
            ax.plot(d.t, s1[k], color="tab:blue", lw=1.0, label="fitted")
            ax.set_ylabel(sig, fontsize=8)
            lo, hi = d.t[d.mask][0], d.t[d.mask][-1]
            if lo > d.t[0] or hi < d.t[-1]:
                ax.axvspan(lo, hi, color="tab:green", alpha=0.06)
        axes[0, 0].legend(loc="upper right", fontsize=8)
        axes[0, 0].set_title(f"{d.name}: measured and simulated, before and after the fit")
        axes[-1, 0].set_xlabel("time (s)")
        fig.tight_layout()
        path = out / f"overlay-{d.name}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)
    return files


def table(result: dict[str, Any]) -> str:
    """Return the result as text: a line per parameter, the RMS per signal, the totals."""
    lines = [f"{'parameter':24} {'start':>11} {'fitted':>11} {'stderr':>10}  identifiable"]
    for name, v in result["parameters"].items():
        flag = "yes" if v["identifiable"] else "NO: " + "; ".join(v["not_identifiable_because"])
        lines.append(
            f"{name:24} {v['start']:11.5g} {v['fitted']:11.5g} {v['stderr']:10.3g}  {flag}"
        )
    lines.append(f"{'recording.signal':40} {'rms before':>11} {'rms after':>11}")
    for rec, sigs in result["rms"].items():
        for sig, v in sigs.items():
            lines.append(f"{rec + '.' + sig:40} {v['before']:11.4g} {v['after']:11.4g}")
    lines.append(
        f"rms_ratio {result['rms_ratio']:.4g}, {result['evaluations']} evaluations in "
        f"{result['wall_s']:.1f} s, {result['message']}"
    )
    return "\n".join(lines)
