"""Public contract of the plant: inputs per cycle and the outputs it reports.

The PLC and the ECU (later issues) only see these records, never the plant's internals.
Per-element tuples follow the transmission's element order (``Bench.element_names``).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, fields
from typing import Any

#: pawl states of the park lock, by code (``PARK_*`` of :mod:`bench_server.plant.models.park_lock`)
PARK_STATE_NAMES = ("out", "tip", "drop", "engaged")


@dataclass(frozen=True, slots=True)
class PlantInputs:
    """Commands held constant over one cycle.

    :param valve_command_ma: valve command per shift element (mA).
    :param pump_on: oil pump active (no actuator pressure without it).
    :param drives_enabled: both dynamometers enabled.
    :param input_torque_set_nm: input machine torque set point.
    :param output_speed_set_rad_s: output machine speed set point.
    :param park_request: P commanded (park-by-wire); not P otherwise.
    """

    valve_command_ma: tuple[float, ...]
    pump_on: bool = True
    drives_enabled: bool = True
    input_torque_set_nm: float = 0.0
    output_speed_set_rad_s: float = 0.0
    park_request: bool = False


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """State at the end of a cycle (sensor values are those of the cycle's last substep).

    The park lock's fields (``park_*``) keep their defaults while it is disabled:
    ``park_state`` is one of :data:`PARK_STATE_NAMES`, ``park_torque_nm`` the torque the
    pawl puts on the output shaft in the cycle's last substep.
    """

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
    park_state: str = "out"
    park_engaged: bool = False
    park_ratchet_count: int = 0
    park_torque_nm: float = 0.0
    park_release_blocked: bool = False


#: the fields of :class:`PlantOutputs`, in order
OUTPUT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(PlantOutputs))
_values = operator.attrgetter(*OUTPUT_FIELDS)
_AT = {n: i for i, n in enumerate(OUTPUT_FIELDS)}


def output_values(out: PlantOutputs) -> tuple[Any, ...]:
    """Return the fields of ``out`` in order (``PlantOutputs(*values)`` is ``out`` again)."""
    return _values(out)


def input_values(u: PlantInputs) -> tuple[Any, ...]:
    """Return the fields of ``u`` in order (``PlantInputs(*values)`` is ``u`` again)."""
    return (u.valve_command_ma, u.pump_on, u.drives_enabled, u.input_torque_set_nm,
            u.output_speed_set_rad_s, u.park_request)  # fmt: skip


def replaced(out: PlantOutputs, **changes: Any) -> PlantOutputs:
    """Return ``out`` with ``changes`` (what ``dataclasses.replace`` does, in half the time)."""
    v = list(_values(out))
    for name, value in changes.items():
        v[_AT[name]] = value
    return PlantOutputs(*v)
