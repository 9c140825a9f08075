"""The plant: transmission components and their physics, pure and deterministic.

Nothing in this package reads clocks, opens sockets, awaits, or imports protocol libraries.
"""

from bench_server.plant.friction import (
    EventFriction,
    FrictionMode,
    KpkiFriction,
    TanhFriction,
    clutch_capacity_nm,
)
from bench_server.plant.hydraulics import ActuatorState, ClutchActuator, Transition
from bench_server.plant.lookup import LookupTable
from bench_server.plant.params import (
    ActuatorParams,
    FrictionCharacteristic,
    KpkiParams,
    Pt2Params,
)
from bench_server.plant.poles import EulerCheck, euler_check, k_pi_min, kpki_poles

__all__ = [
    "ActuatorParams",
    "ActuatorState",
    "ClutchActuator",
    "EulerCheck",
    "EventFriction",
    "FrictionCharacteristic",
    "FrictionMode",
    "KpkiFriction",
    "KpkiParams",
    "LookupTable",
    "Pt2Params",
    "TanhFriction",
    "Transition",
    "clutch_capacity_nm",
    "euler_check",
    "k_pi_min",
    "kpki_poles",
]
