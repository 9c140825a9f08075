"""Park lock end-of-line test: ratchet speed, hold torque, release under load.

As a bench would run it, on the compiled plant with the park lock enabled (whatever the
configuration says) and all shift elements open, so the output machine alone turns the
output shaft:

* **ratchet sweep**: per output speed, the output machine holds the speed (speed control)
  and P is commanded for ``window_pitches`` pitches of the park gear.  Below the ratchet
  speed the pawl seats (the lock stops the shaft), above it the flanks throw it out once per
  pitch.  Between the fastest speed that seated and the slowest that did not, the ratchet
  speed is found by bisection and compared with ``w_max = theta_gap / t_drop``;
* **hold**: output at ``engage_speed_rad_s`` (20-50 rpm on a bench), P commanded: the pawl
  seats within one pitch plus the backlash; the output machine keeps pushing against the
  lock (set point ``push_speed_rad_s``: its speed PI winds up) until the pawl holds
  ``hold_torque_nm``, then holds it for ``hold_s`` (set point 0: the integrator keeps the
  torque); no slip means the pawl stays seated and the twist stays within
  ``beta / 2 + T / k``;
* **release under load**: not-P at the held torque.  At ``hold_torque_nm`` (below the
  actuator's limit ``(F_act - F_spring) r_park / mu_p``) the pawl comes out; at
  ``overload_nm`` (above it) it stays in until the output machine unloads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.plant.kernel import FastBench
from bench_server.plant.models.dyno import D_TOUTM
from bench_server.plant.models.park_lock import PV_LOCK, PV_PHI
from bench_server.plant.ports import PARK_STATE_NAMES, PlantInputs, PlantOutputs

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

RPM = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class ParkSetup:
    """Set-up of the park lock experiment."""

    speeds_rad_s: tuple[float, ...] = (2.0, 4.0, 6.0, 8.0, 9.0, 11.0, 12.0, 14.0, 17.0, 21.0)
    bisections: int = 8
    spin_up_s: float = 0.3
    window_pitches: float = 4.0
    engage_speed_rad_s: float = 3.0
    push_speed_rad_s: float = 0.5
    hold_torque_nm: float = 880.0
    overload_nm: float = 1100.0
    hold_s: float = 0.5
    unload_rate_rad_s: float = 0.5


@dataclass
class Trace:
    """Output speed, pawl state, park and output machine torque, ratchet count per cycle."""

    t_s: list[float]
    w_out_rad_s: list[float]
    state: list[int]
    park_torque_nm: list[float]
    machine_torque_nm: list[float]
    ratchets: list[int]

    @classmethod
    def empty(cls) -> Trace:
        """Return a trace without samples."""
        return cls([], [], [], [], [], [])

    def add(self, o: PlantOutputs, machine_nm: float) -> None:
        """Append one cycle's outputs and the measured output machine torque."""
        self.t_s.append(o.t_s)
        self.w_out_rad_s.append(o.w_out_rad_s)
        self.state.append(PARK_STATE_NAMES.index(o.park_state))
        self.park_torque_nm.append(o.park_torque_nm)
        self.machine_torque_nm.append(machine_nm)
        self.ratchets.append(o.park_ratchet_count)

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """Return the columns as arrays."""
        return {k: np.asarray(v, dtype=np.float64) for k, v in vars(self).items()}


class _Rig:
    """One bench with the park lock and a step of the bench's commands."""

    def __init__(self, params: BenchParams) -> None:
        self.bench = FastBench(replace(params, park=replace(params.park, enabled=True)))
        self.p = self.bench.params.park
        self.idle = (0.0,) * self.bench.ne
        self.trace: Trace | None = None

    def step(self, w_set: float, park: bool, drives: bool = True) -> PlantOutputs:
        o = self.bench.step(PlantInputs(self.idle, True, drives, 0.0, w_set, park_request=park))
        if self.trace is not None:
            self.trace.add(o, float(self.bench.state.dyno[0, D_TOUTM]))
        return o

    def spin(self, w: float, s: ParkSetup) -> None:
        self.bench.reset()
        for _ in range(round(s.spin_up_s / self.bench.params.cycle_s)):
            self.step(w, False)


def _try(rig: _Rig, w: float, s: ParkSetup) -> dict[str, Any]:
    """Command P at output speed ``w`` (held by the output machine); seated or ratcheting."""
    rig.spin(w, s)
    cyc = rig.bench.params.cycle_s
    pitch = 2.0 * math.pi / rig.p.teeth
    n = round(s.window_pitches * pitch / abs(w) / cyc)
    phi0 = rig.bench.state.park[0, PV_PHI]
    o = rig.bench.outputs()
    for k in range(n):
        o = rig.step(w, True)
        if o.park_engaged:
            return {"speed_rad_s": w, "engaged": True, "ratchet_events": o.park_ratchet_count,
                    "time_to_engage_s": (k + 1) * cyc}  # fmt: skip
    turned = float(abs(rig.bench.state.park[0, PV_PHI] - phi0)) / pitch
    return {"speed_rad_s": w, "engaged": False, "ratchet_events": o.park_ratchet_count,
            "pitches": turned}  # fmt: skip


def sweep(rig: _Rig, s: ParkSetup) -> dict[str, Any]:
    """Coarse sweep, then bisection between the fastest seat and the slowest ratchet."""
    points = [_try(rig, w, s) for w in s.speeds_rad_s]
    lo = max((p["speed_rad_s"] for p in points if p["engaged"]), default=0.0)
    hi = min((p["speed_rad_s"] for p in points if not p["engaged"]), default=math.inf)
    for _ in range(s.bisections if math.isfinite(hi) else 0):
        mid = 0.5 * (lo + hi)
        if _try(rig, mid, s)["engaged"]:
            lo = mid
        else:
            hi = mid
    above = [p for p in points if p["speed_rad_s"] >= hi]
    theory = rig.p.ratchet_speed_rad_s
    return {
        "points": points,
        "ratchet_speed_rad_s": hi,
        "ratchet_speed_rpm": hi * RPM,
        "theory_ratchet_speed_rad_s": theory,
        "ratchet_speed_rel_error": (hi - theory) / theory,
        "resolution_rad_s": hi - lo,
        "engaged_below_ratchet_speed": all(p["engaged"] for p in points if p["speed_rad_s"] < lo)
        and lo > 0.0,
        "ratchet_events": sum(p["ratchet_events"] for p in above),
        "ratchets_per_pitch": [p["ratchet_events"] / p["pitches"] for p in above],
    }


def _hold(rig: _Rig, s: ParkSetup, target_nm: float) -> dict[str, Any]:
    """Seat from ``engage_speed_rad_s``, push to ``target_nm``, hold it ``hold_s``."""
    cyc = rig.bench.params.cycle_s
    rig.spin(s.engage_speed_rad_s, s)
    st = rig.bench.state.park[0]
    phi0 = st[PV_PHI]
    # the speed PI pushes with kp (e + x); back at set point 0 its integrator x holds kp x
    push_nm = target_nm + rig.bench.params.output_dyno.kp_nm_s_rad * s.push_speed_rad_s
    o = rig.step(s.engage_speed_rad_s, True)
    for _ in range(round(10.0 / cyc)):
        if o.park_engaged and -o.park_torque_nm >= push_nm:
            break
        o = rig.step(s.push_speed_rad_s if o.park_engaged else s.engage_speed_rad_s, True)
    lock = float(st[PV_LOCK])
    turned = lock - float(phi0)
    twist, slip, held = 0.0, 0.0, []
    for _ in range(round(s.hold_s / cyc)):
        o = rig.step(0.0, True)  # the PI keeps its integrator: the torque stays
        twist = max(twist, abs(float(st[PV_PHI]) - lock))
        slip = max(slip, 0.0 if o.park_engaged else abs(o.w_out_rad_s))
        held.append(-o.park_torque_nm)
    bound = 0.5 * rig.p.backlash_rad + max(held) / rig.p.stiffness_nm_rad
    return {
        "target_nm": target_nm,
        "hold_torque_nm": float(np.mean(held)),
        "engaged_throughout": bool(o.park_engaged and slip == 0.0),
        "turned_to_lock_rad": turned,
        "within_pitch_plus_backlash": bool(
            turned <= 2.0 * math.pi / rig.p.teeth + rig.p.backlash_rad
        ),
        "max_twist_rad": twist,
        "twist_bound_rad": bound,
        "twist_bounded": bool(twist <= bound * 1.01),
    }


def _release(rig: _Rig, s: ParkSetup, target_nm: float) -> dict[str, Any]:
    """Hold ``target_nm``, command not-P; unload slowly until the pawl comes out."""
    held = _hold(rig, s, target_nm)
    cyc = rig.bench.params.cycle_s
    o = rig.step(0.0, False)
    at_load = not o.park_engaged
    w_set, k = 0.0, 1
    while o.park_engaged and k < round(3.0 / cyc):
        w_set -= s.unload_rate_rad_s * cyc  # the speed PI lowers its torque
        before = -o.park_torque_nm
        o = rig.step(w_set, False)
        k += 1
    return {
        "hold": held,
        "held_nm": held["hold_torque_nm"],
        "released_at_load": at_load,
        "released": not o.park_engaged,
        "released_at_nm": held["hold_torque_nm"] if at_load else before,
        "delay_s": k * cyc,
    }


def run(
    params: BenchParams, setup: ParkSetup | None = None
) -> tuple[dict[str, Any], dict[str, dict[str, NDArray[np.float64]]]]:
    """Run the sweep, the hold and both releases; return the JSON result and the traces."""
    s = setup or ParkSetup()
    rig = _Rig(params)
    p = rig.p
    found = sweep(rig, s)
    traces: dict[str, dict[str, NDArray[np.float64]]] = {}
    rig.trace = Trace.empty()
    _try(rig, 1.5 * p.ratchet_speed_rad_s, s)
    traces["ratchet at 1.5 w_max"] = rig.trace.arrays()
    rig.trace = Trace.empty()
    release = _release(rig, s, s.hold_torque_nm)
    hold = release.pop("hold")
    traces["seat, hold, release"] = rig.trace.arrays()
    rig.trace = None
    overload = _release(rig, s, s.overload_nm)
    del overload["hold"]
    result = {
        "setup": {
            "teeth": p.teeth,
            "gap_angle_rad": p.gap_angle_rad,
            "backlash_rad": p.backlash_rad,
            "drop_time_s": p.drop_time_s,
            "stiffness_nm_rad": p.stiffness_nm_rad,
            "release_limit_nm": p.release_limit_nm,
            "h_s": rig.bench.params.h_s,
            "cycle_s": rig.bench.params.cycle_s,
        },
        **{k: v for k, v in found.items() if k != "points"},
        "sweep": found["points"],
        "hold_torque_nm": hold["hold_torque_nm"],
        "hold": hold,
        "release_under_load": {"at_hold_torque": release, "above_release_limit": overload},
    }
    return result, traces
