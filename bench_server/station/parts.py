"""What a station is made of: its parts, the ``[start]`` state, the matrix it talks to.

:mod:`bench_server.config.station` builds these from configuration; the station never reads
the configuration itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.core.image import ProcessImage
    from bench_server.core.signals import Catalog
    from bench_server.ecu.tcu import TcuParams
    from bench_server.ecu.uds.server import UdsParams
    from bench_server.plant.bench import BenchParams
    from bench_server.plant.defects import Defect
    from bench_server.plant.sensors import SensingParams
    from bench_server.plc.program import PlcParams


#: control ``set_param`` names kept from before the PLC, now PLC commands
PLC_ALIASES = {
    "input_torque_nm": "input_torque_set_nm",
    "output_speed_rad_s": "output_speed_set_rad_s",
    "pump_on": "pump_on",
    "drives_enabled": "drives_enable",
}


def plant_value_names(params: BenchParams) -> dict[str, tuple[str, int]]:
    """Measured plant values: name -> (``PlantOutputs`` field, index; -1 for scalars).

    Per element: ``pressure_bar.<el>``, ``slip_rad_s.<el>``, ``element_torque_nm.<el>``; per
    shaft: ``shaft_speed_rad_s.<shaft>``; the park lock's ``park_torque_nm`` (the torque the
    pawl holds against the output machine), ``park_engaged`` and ``park_ratchet_count``.
    """
    tr = params.train
    out: dict[str, tuple[str, int]] = {
        "loss_power_w": ("loss_power_w", -1),
        "sim_time_s": ("t_s", -1),
        "park_torque_nm": ("park_torque_nm", -1),
        "park_engaged": ("park_engaged", -1),
        "park_ratchet_count": ("park_ratchet_count", -1),
        "line_pressure_bar": ("line_pressure_bar", -1),
        "dyno_speed_rad_s.input": ("w_dyno_in_rad_s", -1),
        "dyno_speed_rad_s.output": ("w_dyno_out_rad_s", -1),
    }
    for i, el in enumerate(tr.element_names):
        out[f"pressure_bar.{el}"] = ("pressures_bar", i)
        out[f"slip_rad_s.{el}"] = ("slip_rad_s", i)
        out[f"element_torque_nm.{el}"] = ("element_torque_nm", i)
    for i, sh in enumerate(tr.shaft_names):
        out[f"shaft_speed_rad_s.{sh}"] = ("shaft_speeds_rad_s", i)
    return out


@dataclass(frozen=True, slots=True)
class StartState:
    """The ``[start]`` state of the bench (and what a gear name means in pressures)."""

    gear: str | None
    output_speed_rad_s: float
    hold_pressure_bar: float
    pump_on: bool
    drives_enabled: bool
    input_torque_nm: float


class Matrix(Protocol):
    """The CAN communication matrix as the station uses it (``bench_server.io.can_matrix``)."""

    counters: Any

    def protection(self) -> dict[int, tuple[Any, tuple[int, ...]]]:
        """Every message's checksum protection and alive-counter bits, by frame id."""

    @property
    def rx_ids(self) -> frozenset[int]:
        """Ids of the mapped receive messages."""

    def receive_frame(self, can_id: int, data: bytes, t_s: float) -> bool:
        """Check and decode one received frame; return whether it was accepted."""

    def command(self, t_s: float) -> dict[str, float] | None:
        """Return the received TCU commands while every receive message is fresh."""

    def due(self, t_s: float, value: Callable[[str], float]) -> list[tuple[int, bytes]]:
        """Encode the transmit messages whose cycle has come."""


@dataclass(frozen=True)
class StationParts:
    """What a station is made of, built from configuration by :mod:`bench_server.config`."""

    params: BenchParams
    plant: Any
    tcu: TcuParams
    uds: UdsParams
    plc: PlcParams
    start: StartState
    catalog: Catalog
    intermediate_shaft: str = ""
    matrix: Matrix | None = None
    image: ProcessImage | None = None
    defects: tuple[Defect, ...] = ()
    sensing: SensingParams | None = None
