"""Parameters of the dynamometers: input machine in torque, output machine in speed control.

The machines' equations are :func:`bench_server.plant.models.dyno.input_machine` and
:func:`~bench_server.plant.models.dyno.output_machine`.  In words: both machines are
induction dynamometers whose rotor inertia adds to the shaft they drive.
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
