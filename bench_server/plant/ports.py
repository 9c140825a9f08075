"""Public contract of the plant: inputs per cycle and the outputs it reports.

The PLC and the ECU (later issues) only see these records, never the plant's internals.
Per-element tuples follow the transmission's element order (``Bench.element_names``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PlantInputs:
    """Commands held constant over one cycle.

    :param valve_command_ma: valve command per shift element (mA).
    :param pump_on: oil pump active (no actuator pressure without it).
    :param drives_enabled: both dynamometers enabled.
    :param input_torque_set_nm: input machine torque set point.
    :param output_speed_set_rad_s: output machine speed set point.
    """

    valve_command_ma: tuple[float, ...]
    pump_on: bool = True
    drives_enabled: bool = True
    input_torque_set_nm: float = 0.0
    output_speed_set_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """State at the end of a cycle (sensor values are those of the cycle's last substep)."""

    t_s: float
    shaft_speeds_rad_s: tuple[float, ...]
    w_in_rad_s: float
    w_out_rad_s: float
    t_in_nm: float
    t_out_nm: float
    pressures_bar: tuple[float, ...]
    actuator_states: tuple[str, ...]
    slip_rad_s: tuple[float, ...]
    element_torque_nm: tuple[float, ...]
    loss_power_w: float
    kinetic_energy_j: float
    oil_temperature_c: float = 80.0
    line_pressure_bar: float = 20.0
    w_dyno_in_rad_s: float = 0.0
    w_dyno_out_rad_s: float = 0.0
