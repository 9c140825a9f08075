"""Dynamometers of the bench: input machine in torque control, output machine in speed control.

Both machines are induction dynamometers whose rotor inertia adds to the shaft they drive.
Their electrical torque follows its demand through a first-order lag ``tau_T``; the demand is
limited to ``+-torque_max_nm``.

* **Input machine** (torque control): demand = set torque, limited, and reduced by a
  proportional speed limiter so that ``|w| <= speed_max_rad_s`` (``T <= k_lim (w_max - w)``
  and ``T >= -k_lim (w_max + w)``).
* **Output machine** (speed control): PI on ``w_set - w`` with gain ``kp`` and integral time
  ``ti`` (anti-windup as Modelica LimPID, Ni = 0.9), demand limited to the torque limit.

Disabled drives demand zero torque (the PI integrator is cleared).
Torque sensors sit on the shafts between rotor and transmission:
``T_in = T_machine_in - J_in dw_in/dt`` and ``T_out = -(T_machine_out - J_out dw_out/dt)``
(the torque the transmission delivers to the load, positive when driving it forward).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class InputDynoParams:
    """Input machine (torque control)."""

    inertia_kg_m2: float = 0.15
    torque_max_nm: float = 400.0
    speed_max_rad_s: float = 700.0
    speed_limiter_nm_s_rad: float = 20.0
    torque_time_constant_s: float = 0.002


@dataclass(frozen=True, slots=True)
class OutputDynoParams:
    """Output machine (speed control)."""

    inertia_kg_m2: float = 1.0
    torque_max_nm: float = 3000.0
    kp_nm_s_rad: float = 60.0
    ti_s: float = 0.1
    torque_time_constant_s: float = 0.002


class InputDyno:
    """Input machine: limited torque demand through a first-order lag."""

    __slots__ = ("params", "torque_nm")

    def __init__(self, params: InputDynoParams) -> None:
        """Start with zero torque."""
        self.params = params
        self.torque_nm = 0.0

    def reset(self) -> None:
        """Zero torque."""
        self.torque_nm = 0.0

    def step(self, torque_set_nm: float, w_rad_s: float, enabled: bool, dt_s: float) -> float:
        """Return this step's machine torque and advance its lag."""
        p = self.params
        t = self.torque_nm
        if enabled:
            dem = torque_set_nm
            t_max = p.torque_max_nm
            dem = t_max if dem > t_max else (-t_max if dem < -t_max else dem)
            hi = p.speed_limiter_nm_s_rad * (p.speed_max_rad_s - w_rad_s)
            lo = -p.speed_limiter_nm_s_rad * (p.speed_max_rad_s + w_rad_s)
            dem = hi if dem > hi else (lo if dem < lo else dem)
        else:
            dem = 0.0
        self.torque_nm = t + dt_s * (dem - t) / p.torque_time_constant_s
        return t


class OutputDyno:
    """Output machine: PI speed control with torque limit and torque lag."""

    __slots__ = ("params", "torque_nm", "x_i")

    NI = 0.9

    def __init__(self, params: OutputDynoParams) -> None:
        """Start with zero torque and an empty integrator."""
        self.params = params
        self.torque_nm = 0.0
        self.x_i = 0.0

    def reset(self) -> None:
        """Zero torque and integrator."""
        self.torque_nm = 0.0
        self.x_i = 0.0

    def step(self, w_set_rad_s: float, w_rad_s: float, enabled: bool, dt_s: float) -> float:
        """Return this step's machine torque and advance the controller and the lag."""
        p = self.params
        t = self.torque_nm
        if enabled:
            e = w_set_rad_s - w_rad_s
            u = p.kp_nm_s_rad * (e + self.x_i)
            t_max = p.torque_max_nm
            dem = t_max if u > t_max else (-t_max if u < -t_max else u)
            self.x_i += dt_s * (e + (dem - u) / (p.kp_nm_s_rad * self.NI)) / p.ti_s
        else:
            dem = 0.0
            self.x_i = 0.0
        self.torque_nm = t + dt_s * (dem - t) / p.torque_time_constant_s
        return t
