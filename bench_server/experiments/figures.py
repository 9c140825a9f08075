"""PNG figures of the experiments (matplotlib, Agg backend, no display needed)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from pathlib import Path

    from matplotlib.figure import Figure
    from numpy.typing import NDArray

    from bench_server.experiments.actuator import ActuatorTrace
    from bench_server.experiments.friction import Trace
    from bench_server.experiments.friction_steps import StepTrace
    from bench_server.experiments.overlap_shift import ShiftTrace
    from bench_server.runtime.timing_log import LogHeader


def _figure(rows: int, cols: int, size: tuple[float, float]) -> Figure:
    import matplotlib as mpl

    mpl.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    fig.subplots(rows, cols, squeeze=False)
    return fig


def _save(fig: Figure, out: Path, name: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fig.savefig(path, dpi=110)
    return path


def friction_figure(traces: dict[str, Trace], out: Path) -> list[Path]:
    """Spring and friction force per model over time (paper Fig. 10) and |v| (log scale)."""
    fig = _figure(len(traces), 2, (12.0, 3.0 * len(traces)))
    axes = fig.axes
    for row, (name, tr) in enumerate(traces.items()):
        ax_f, ax_v = axes[2 * row], axes[2 * row + 1]
        ax_f.plot(tr.t_s, tr.f_spring_n, label="spring force F_c")
        ax_f.plot(tr.t_s, tr.f_fric_n, label="friction force F", alpha=0.8)
        ax_f.set_title(f"{name}: forces")
        ax_f.set_xlabel("t / s")
        ax_f.set_ylabel("F / N")
        ax_f.legend(loc="lower right")
        ax_v.semilogy(tr.t_s, np.maximum(np.abs(tr.v_m_s), 1e-12))
        ax_v.set_title(f"{name}: |v_rel|")
        ax_v.set_xlabel("t / s")
        ax_v.set_ylabel("|v| / (m/s)")
        ax_v.set_ylim(1e-9, 1e-1)
    return [_save(fig, out, "friction.png")]


def friction_steps_figure(traces: dict[str, StepTrace], out: Path) -> list[Path]:
    """Relative speed and friction force after the force steps (paper Fig. 12)."""
    fig = _figure(2, len(traces), (4.5 * len(traces), 6.0))
    axes = fig.axes
    n = len(traces)
    for col, (name, tr) in enumerate(traces.items()):
        ax_v, ax_f = axes[col], axes[n + col]
        ax_v.plot(tr.t_s * 1e3, tr.v_m_s)
        ax_v.set_title(f"{name}: v_rel")
        ax_v.set_ylabel("v / (m/s)")
        ax_f.plot(tr.t_s * 1e3, tr.f_fric_n, color="C1")
        ax_f.set_title(f"{name}: friction force")
        ax_f.set_xlabel("t / ms")
        ax_f.set_ylabel("F / N")
    return [_save(fig, out, "friction_steps.png")]


def actuator_figure(traces: dict[str, ActuatorTrace], out: Path) -> list[Path]:
    """Pressure, gap variable s and active state per scenario (paper Figs. 4 and 5)."""
    fig = _figure(4, len(traces), (4.5 * len(traces), 10.0))
    axes = fig.axes
    n = len(traces)
    for col, (name, tr) in enumerate(traces.items()):
        ax_full, ax_p, ax_s, ax_st = (axes[k * n + col] for k in range(4))
        ax_full.plot(tr.t_s, tr.pressure_bar, label="p_s")
        ax_full.plot(tr.t_s, tr.p_set_bar, "--", label="p_set", alpha=0.6)
        ax_full.set_title(f"scenario {name}: pressure")
        ax_full.set_ylabel("p / bar")
        ax_full.legend(loc="upper right")
        ax_p.plot(tr.t_s, tr.pressure_bar)
        ax_p.set_ylim(0.0, 2.0)
        ax_p.set_title("plateaus (zoom)")
        ax_p.set_ylabel("p / bar")
        ax_s.plot(tr.t_s, tr.s, color="C2")
        ax_s.set_ylabel("s")
        ax_st.step(tr.t_s, tr.state + 1, where="post", color="C3")
        ax_st.set_yticks([1, 2, 3, 4], ["S1", "S2", "S3", "S4"])
        ax_st.set_xlabel("t / s")
    return [_save(fig, out, "actuator.png")]


def overlap_shift_figure(traces: dict[float, ShiftTrace], out: Path) -> list[Path]:
    """Pressures (paper Fig. 14) and w_in, T_in, T_out (Fig. 15), one curve per tau."""
    fig = _figure(2, 2, (12.0, 8.0))
    ax_p, ax_w, ax_ti, ax_to = fig.axes
    for tau, tr in traces.items():
        label = f"tau = {tau * 1e3:.0f} ms"
        (line,) = ax_p.plot(tr.t_s, tr.p_c2_bar, label=f"C2, {label}")
        ax_p.plot(tr.t_s, tr.p_c1_bar, "--", color=line.get_color())
        ax_w.plot(tr.t_s, tr.w_in_rad_s, label=label)
        ax_ti.plot(tr.t_s, tr.t_in_nm, label=label)
        ax_to.plot(tr.t_s, tr.t_out_nm, label=label)
    ax_p.set_title("pressures: C2 (solid), C1 (dashed)")
    ax_p.set_ylabel("p / bar")
    ax_w.set_title("input speed")
    ax_w.set_ylabel("w_in / (rad/s)")
    ax_ti.set_title("input torque T_in")
    ax_ti.set_ylabel("T / (N m)")
    ax_to.set_title("output torque T_out")
    ax_to.set_ylabel("T / (N m)")
    for ax in fig.axes:
        ax.set_xlabel("t after C2 command / s")
        ax.set_xlim(0.0, max(tr.t_s[-1] for tr in traces.values()))
    ax_w.legend(loc="upper right", fontsize=8)
    return [_save(fig, out, "overlap_shift.png")]


def ratios_figure(
    traces: dict[str, NDArray[np.float64]], design: dict[str, float], cycle_s: float, out: Path
) -> list[Path]:
    """Deviation of R_T from the design ratio during the torque reversal, per gear."""
    fig = _figure(1, 1, (9.0, 5.0))
    ax = fig.axes[0]
    for gear, r_t in traces.items():
        ax.plot(np.arange(len(r_t)) * cycle_s, r_t - design[gear], label=f"gear {gear}")
    ax.set_title("R_T - design during the input-torque reversal")
    ax.set_xlabel("t after reversal start / s")
    ax.set_ylabel("delta R")
    ax.legend(ncol=5, fontsize=8)
    return [_save(fig, out, "ratios_dynamic.png")]


def park_lock_figure(traces: dict[str, dict[str, NDArray[np.float64]]], out: Path) -> list[Path]:
    """Output speed, pawl state and torques per park lock scenario (one column each)."""
    from bench_server.plant.ports import PARK_STATE_NAMES

    fig = _figure(3, len(traces), (6.0 * len(traces), 8.0))
    axes = fig.axes
    n = len(traces)
    for col, (name, tr) in enumerate(traces.items()):
        ax_w, ax_s, ax_t = (axes[k * n + col] for k in range(3))
        t = tr["t_s"] - tr["t_s"][0]
        ax_w.plot(t, tr["w_out_rad_s"])
        ax_w.set_title(f"{name}: output speed")
        ax_w.set_ylabel("w_out / (rad/s)")
        ax_s.step(t, tr["state"], where="post", color="C3")
        ax_s.set_yticks(range(len(PARK_STATE_NAMES)), PARK_STATE_NAMES)
        ax_s.set_title("pawl state (dotted: ratchet count)")
        ax_n = ax_s.twinx()
        ax_n.plot(t, tr["ratchets"], ":", color="C0")
        ax_n.set_ylabel("ratchets")
        ax_t.plot(t, -tr["park_torque_nm"], label="held by the pawl")
        ax_t.plot(t, tr["machine_torque_nm"], "--", label="output machine", alpha=0.8)
        ax_t.set_title("torque")
        ax_t.set_ylabel("T / (N m)")
        ax_t.set_xlabel("t / s")
        ax_t.legend(loc="upper left", fontsize=8)
    return [_save(fig, out, "park_lock.png")]


def timing_figure(header: LogHeader, recs: NDArray[Any], out: Path) -> list[Path]:
    """Histograms (log counts) and time series of latency, jitter and execution time."""
    fig = _figure(2, 3, (15.0, 7.0))
    axes = fig.axes
    t = recs["deadline_ns"] / 1e9
    series = (
        ("wake latency", recs["latency_ns"] / 1e3),
        ("period jitter", recs["jitter_ns"] / 1e3),
        ("execution time", recs["exec_ns"] / 1e3),
    )
    for col, (name, v) in enumerate(series):
        ax_h, ax_t = axes[col], axes[3 + col]
        if v.size:
            ax_h.hist(v, bins=200, log=True)
        ax_h.set_title(f"{name}: histogram")
        ax_h.set_xlabel("us")
        ax_t.plot(t, v, ",", alpha=0.6)
        ax_t.set_title(f"{name} over time")
        ax_t.set_xlabel("t / s")
        ax_t.set_ylabel("us")
    overruns = t[recs["overrun"] != 0]
    if overruns.size:
        axes[5].plot(overruns, np.zeros_like(overruns), "r|", label="overrun")
        axes[5].legend(loc="upper right")
    fig.suptitle(f"{recs.size} cycles at {header.period_ns / 1e3:g} us")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return [out]


def drag_figure(curves: dict[str, NDArray[np.float64]], speeds: Any, out: Path) -> list[Path]:
    """Drag torque of every element over slip speed, one line per element and temperature."""
    fig = _figure(1, 1, (8.0, 5.0))
    ax = fig.axes[0]
    for label, y in curves.items():
        ax.plot(speeds, y, marker="o", ms=3, label=label, ls="--" if " 40 " in label else "-")
    ax.set_xlabel("slip speed / (rad/s)")
    ax.set_ylabel("drag torque / N*m")
    ax.legend(fontsize=7, ncol=2)
    return [_save(fig, out, "drag.png")]
