"""The overlapping gearshift of paper section 3 and its sleep-time study.

Five steps (paper Fig. 13) on a single-swap upshift, default 3 -> 4 (off-going C1 = K81,
on-coming C2 = K27, docs/configuration.md), at constant output speed and constant input torque:

I   initialise: rolling in the old gear, ``settle_s``;
II  activate C2 at ``shift_pressure_bar``;
III sleep ``tau``;
IV  deactivate C1;
V   ``adjust_delay_s`` after C2 synchronised (its slip below ``sync_slip_rad_s``), raise
    C2 to ``hold_pressure_bar``.

Per tau, relative to the C2 command (t = 0, also the start of C2's pressure rise):

* ``sync_time_s`` -- C2's slip falls below ``sync_slip_rad_s`` for good;
* ``c1_breakaway_s`` -- C1 starts slipping (|slip| > ``sync_slip_rad_s``);
* ``c2_contact_s`` -- C2's plunger presses its discs (torque above its drag level);
* ``trigger`` -- ``C1_falling`` if C2 already had contact when C1 broke away (the old gear
  was held until C1's falling pressure let go: a tie-up), else ``C2_rising`` (C1 was free
  before C2 gripped, so C2's rising pressure synchronised);
* ``tie_up_s`` / ``tie_up`` -- time C2 transmitted torque while C1 still held (> 10 ms);
* ``tie_up_energy_j`` -- friction energy dissipated in C1 and C2 during the tie-up: the
  paper's "additional, undesirable strain";
* ``peak_t_out_nm``, ``peak_t_in_nm`` -- largest sensor torques after the C2 command (the
  lock-up at synchronisation dominates them in every case), ``min_t_out_nm`` -- the dip
  of the output torque a tie-up causes;
* ``energy_c1_j``, ``energy_c2_j`` -- friction energy dissipated in C1 and in C2 over the
  whole shift (includes the synchronisation work, which a flare before C2 grips raises);
* ``w_in_peak_rad_s`` -- input speed flare when C1 lets go before C2 grips.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.hydraulics import valve_command_for
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

TIE_UP_MIN_S = 0.01


@dataclass(frozen=True, slots=True)
class ShiftSetup:
    """Set-up of the overlap shift."""

    from_gear: str = "3"
    to_gear: str = "4"
    taus_s: tuple[float, ...] = (0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
    output_speed_rad_s: float = 100.0
    input_torque_nm: float = 30.0
    shift_pressure_bar: float = 6.0
    hold_pressure_bar: float = 12.0
    adjust_delay_s: float = 0.1
    settle_s: float = 0.3
    after_s: float = 1.0
    sync_slip_rad_s: float = 0.5


def swap(params: BenchParams, from_gear: str, to_gear: str) -> tuple[str, str]:
    """Return (off-going C1, on-coming C2) of a single-swap shift.

    :raises ValueError: if the gears are unknown or differ by more than one element.
    """
    gears = params.train.gears
    for g in (from_gear, to_gear):
        if g not in gears:
            raise BenchValueError(f"unknown gear {g!r}; gears: {', '.join(gears)}")
    old, new = set(gears[from_gear].elements), set(gears[to_gear].elements)
    off, on = old - new, new - old
    if len(off) != 1 or len(on) != 1:
        raise BenchValueError(
            f"{from_gear} -> {to_gear} is not a single-swap shift "
            f"(off {sorted(off)}, on {sorted(on)})"
        )
    return off.pop(), on.pop()


@dataclass(frozen=True, slots=True)
class ShiftTrace:
    """Per-cycle trace of one shift, t = 0 at the C2 command."""

    t_s: NDArray[np.float64]
    p_c1_bar: NDArray[np.float64]
    p_c2_bar: NDArray[np.float64]
    w_in_rad_s: NDArray[np.float64]
    t_in_nm: NDArray[np.float64]
    t_out_nm: NDArray[np.float64]
    slip_c1: NDArray[np.float64]
    slip_c2: NDArray[np.float64]
    torque_c1: NDArray[np.float64]
    torque_c2: NDArray[np.float64]


def shift(params: BenchParams, setup: ShiftSetup, tau_s: float) -> ShiftTrace:
    """Run the five-step procedure once for ``tau_s``."""
    c1, c2 = swap(params, setup.from_gear, setup.to_gear)
    names = params.train.element_names
    i1, i2 = names.index(c1), names.index(c2)
    act = params.elements[0].actuator
    hold = valve_command_for(act, setup.hold_pressure_bar)
    cmd = [hold if n in params.train.gears[setup.from_gear].elements else 0.0 for n in names]
    bench = FastBench(params)
    bench.reset(setup.from_gear, setup.output_speed_rad_s, setup.hold_pressure_bar)
    cycle = params.cycle_s

    def inputs() -> PlantInputs:
        return PlantInputs(tuple(cmd), True, True, setup.input_torque_nm, setup.output_speed_rad_s)

    for _ in range(round(setup.settle_s / cycle)):
        bench.step(inputs())
    n = round((tau_s + setup.after_s) / cycle)
    rows = np.empty((n, 10))
    cmd[i2] = valve_command_for(act, setup.shift_pressure_bar)  # II
    released = synced_at = None
    for c in range(n):
        t = c * cycle
        if released is None and t >= tau_s:  # III, IV
            cmd[i1] = 0.0
            released = t
        out = bench.step(inputs())
        if (
            released is not None
            and synced_at is None
            and abs(out.slip_rad_s[i2]) < setup.sync_slip_rad_s
        ):
            synced_at = t
        if synced_at is not None and t >= synced_at + setup.adjust_delay_s:  # V
            cmd[i2] = hold
        rows[c] = (
            t + cycle,
            out.pressures_bar[i1],
            out.pressures_bar[i2],
            out.w_in_rad_s,
            out.t_in_nm,
            out.t_out_nm,
            out.slip_rad_s[i1],
            out.slip_rad_s[i2],
            out.element_torque_nm[i1],
            out.element_torque_nm[i2],
        )
    return ShiftTrace(*(np.ascontiguousarray(rows[:, j]) for j in range(10)))


def _first(mask: NDArray[np.bool_], t: NDArray[np.float64]) -> float | None:
    return float(t[int(np.argmax(mask))]) if mask.any() else None


def metrics(tr: ShiftTrace, params: BenchParams, setup: ShiftSetup) -> dict[str, Any]:
    """Figures of merit of one shift (see the module docstring)."""
    c1, c2 = swap(params, setup.from_gear, setup.to_gear)
    names = params.train.element_names
    drag1 = params.elements[names.index(c1)].drag_torque_nm
    drag2 = params.elements[names.index(c2)].drag_torque_nm
    cycle = params.cycle_s
    thr = setup.sync_slip_rad_s
    slipping2 = np.abs(tr.slip_c2) >= thr
    last = int(np.flatnonzero(slipping2)[-1]) if slipping2.any() else -1
    sync = float(tr.t_s[last + 1]) if last + 1 < len(tr.t_s) else None
    c1_break = _first(np.abs(tr.slip_c1) > thr, tr.t_s)
    contact2 = np.abs(tr.torque_c2) > 5.0 * drag2 + 1.0
    c2_contact = _first(contact2, tr.t_s)
    # C1 still holds: stuck and pressed (torque above its drag level)
    c1_holds = (np.abs(tr.slip_c1) <= thr) & (np.abs(tr.torque_c1) > 5.0 * drag1 + 1.0)
    tied = contact2 & c1_holds & slipping2
    tie = float(np.count_nonzero(tied) * cycle)
    p1 = np.abs(tr.torque_c1 * tr.slip_c1)
    p2 = np.abs(tr.torque_c2 * tr.slip_c2)
    trigger = (
        "C1_falling"
        if c2_contact is not None and (c1_break is None or c2_contact < c1_break)
        else "C2_rising"
    )
    return {
        "off_going": c1,
        "on_coming": c2,
        "sync_time_s": sync,
        "c1_breakaway_s": c1_break,
        "c2_contact_s": c2_contact,
        "trigger": trigger,
        "tie_up_s": tie,
        "tie_up": tie > TIE_UP_MIN_S,
        "tie_up_energy_j": float(np.sum((p1 + p2)[tied]) * cycle),
        "peak_t_out_nm": float(np.max(np.abs(tr.t_out_nm))),
        "min_t_out_nm": float(np.min(tr.t_out_nm)),
        "peak_t_in_nm": float(np.max(np.abs(tr.t_in_nm))),
        "energy_c1_j": float(np.sum(p1) * cycle),
        "energy_c2_j": float(np.sum(p2) * cycle),
        "w_in_peak_rad_s": float(np.max(tr.w_in_rad_s)),
    }


def run(params: BenchParams, setup: ShiftSetup) -> tuple[dict[str, Any], dict[float, ShiftTrace]]:
    """Run the study over ``setup.taus_s``; return the JSON result and the traces."""
    traces = {tau: shift(params, setup, tau) for tau in setup.taus_s}
    per_tau = {f"{round(tau * 1e3):d}": metrics(tr, params, setup) for tau, tr in traces.items()}
    c1, c2 = swap(params, setup.from_gear, setup.to_gear)
    return {
        "setup": {
            "shift": f"{setup.from_gear}->{setup.to_gear}",
            "off_going_c1": c1,
            "on_coming_c2": c2,
            "output_speed_rad_s": setup.output_speed_rad_s,
            "input_torque_nm": setup.input_torque_nm,
            "shift_pressure_bar": setup.shift_pressure_bar,
            "hold_pressure_bar": setup.hold_pressure_bar,
            "adjust_delay_s": setup.adjust_delay_s,
            "t_gap_s": params.elements[0].actuator.t_gap_s,
        },
        "tau_ms": per_tau,
    }, traces
