"""Pydantic models of the bench configuration (TOML), with units in every field name.

Every model forbids unknown keys and is frozen.  Single-field limits (positive masses, times,
...) are pydantic constraints; the physics that ties several fields together (plateau order,
hysteresis order, the kpki non-oscillation bound, explicit-Euler stability) is checked by
:func:`bench_server.config.checks.physics_errors` so that every error can name its field.
Defaults are the values of docs/configuration.md and the paper's friction set-up.
"""

from __future__ import annotations

from itertools import pairwise
from typing import Self

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, model_validator

from bench_server.config.doip import DoipConfig
from bench_server.config.effects import (
    DragConfig,
    FrictionCharacteristicConfig,
    LossesConfig,
    OilConfig,
    ShaftsConfig,
    SupplyConfig,
)
from bench_server.config.faults import FaultsConfig
from bench_server.config.hmi import HmiConfig
from bench_server.config.park_lock import ParkLockConfig
from bench_server.config.sensors import SensorsConfig
from bench_server.config.server import (
    CanConfig,
    ControlConfig,
    ModbusConfig,
    OpcUaConfig,
    PlcConfig,
    RecordConfig,
    RuntimeConfig,
    S7Config,
    SocketcandConfig,
    StartConfig,
    TcuConfig,
    TelemetryConfig,
    UdsConfig,
    UutConfig,
)
from bench_server.core.errors import BenchValueError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class SolverConfig(_Model):
    """Fixed-step integration of the plant."""

    step_s: float = Field(
        1e-4, gt=0.0, le=1e-2, description="explicit-Euler step h of the plant (paper: 1e-4 s)"
    )


class Pt2Config(_Model):
    """Second-order lag of one pressure build-up phase."""

    omega_rad_s: float = Field(gt=0.0, description="natural angular frequency w0 of the PT2")
    damping: float = Field(gt=0.0, description="damping ratio zeta of the PT2")


class ValveConfig(_Model):
    """Valve characteristic: ECU valve command -> actuator target pressure p_set."""

    current_ma: tuple[StrictFloat, ...] = Field(
        (0.0, 1000.0),
        min_length=2,
        strict=False,  # TOML arrays are lists; the items stay strict floats
        description="valve command breakpoints (solenoid current, mA), strictly increasing",
    )
    pressure_bar: tuple[StrictFloat, ...] = Field(
        (0.0, 16.0),
        min_length=2,
        strict=False,
        description="target pressure p_set at each breakpoint (bar, gauge)",
    )

    @model_validator(mode="after")
    def _table_shape(self) -> Self:
        if len(self.current_ma) != len(self.pressure_bar):
            raise BenchValueError(
                f"current_ma has {len(self.current_ma)} entries, "
                f"pressure_bar has {len(self.pressure_bar)}"
            )
        if any(b <= a for a, b in pairwise(self.current_ma)):
            raise BenchValueError("current_ma must be strictly increasing")
        if min(self.pressure_bar) < 0.0:
            raise BenchValueError("pressure_bar must not be negative")
        return self


class ActuatorConfig(_Model):
    """Hydraulic clutch actuator (paper 2.1); defaults in docs/configuration.md."""

    p_base_bar: float = Field(0.2, ge=0.0, description="base pressure p_b of state S1 (bar)")
    p_rs_apply_bar: float = Field(
        1.5, gt=0.0, description="apply plateau p_rs^a at the end of the stroke (bar)"
    )
    dp_rs_apply_bar: float = Field(
        0.2, ge=0.0, description="rise dp_rs^a of the apply plateau over the stroke (bar)"
    )
    p_rs_release_bar: float = Field(
        1.1, gt=0.0, description="release plateau p_rs^d at the start of the return (bar)"
    )
    dp_rs_release_bar: float = Field(
        0.2, ge=0.0, description="fall dp_rs^d of the release plateau over the stroke (bar)"
    )
    t_gap_s: float = Field(0.3, gt=0.0, description="time t_gap to cover the gap (s)")
    p_max_bar: float = Field(20.0, gt=0.0, description="largest actuator pressure (bar)")
    pre_gap_pt2: Pt2Config = Field(
        Pt2Config(omega_rad_s=100.0, damping=0.9),
        description="PT2 of the build-up before the gap is covered (weight 1 - s)",
    )
    post_gap_pt2: Pt2Config = Field(
        Pt2Config(omega_rad_s=50.0, damping=1.0),
        description="PT2 of the build-up after the gap is covered (weight s)",
    )
    valve: ValveConfig = Field(ValveConfig(), description="valve command -> p_set table")


class KpkiConfig(_Model):
    """Extended kpki friction of the reference linear contact (paper 2.2)."""

    k_pi_n_s_m: float = Field(600.0, gt=0.0, description="PI gain K_PI (N*s/m)")
    ti_s: float = Field(2e-3, gt=0.0, description="PI integral time Ti (s); paper: 20 h")
    ni: float = Field(
        0.9, gt=0.0, description="anti-windup factor Ni (tracking time Ni*Ti), as Modelica LimPID"
    )
    v0_plus_m_s: float = Field(5e-4, gt=0.0, description="stick -> slip switch speed v0+ (m/s)")
    v0_minus_m_s: float = Field(
        1e-5, gt=0.0, description="slip -> stick switch speed v0- (m/s), below v0+"
    )


class FrictionBenchmarkConfig(_Model):
    """Haessig-Friedland mass-spring stick-slip set-up (paper Fig. 9, docs/configuration.md)."""

    mass_kg: float = Field(0.1, gt=0.0, description="sliding mass m (kg)")
    spring_n_m: float = Field(100.0, gt=0.0, description="spring stiffness c (N/m)")
    f_stick_n: float = Field(0.25, gt=0.0, description="peak (stick) friction force (N)")
    f_slip_n: float = Field(0.2, gt=0.0, description="slip friction force (N), <= f_stick_n")
    drive_speed_m_s: float = Field(
        2e-3, gt=0.0, description="speed of the spring's free end v_d (m/s), inferred 2 mm/s"
    )
    duration_s: float = Field(6.0, gt=0.0, le=600.0, description="simulated time (s)")
    tanh_v0_m_s: float = Field(
        2.5e-4, gt=0.0, description="speed scale v0 of the classical tanh model (m/s)"
    )
    stribeck_speed_m_s: float = Field(
        1e-3, gt=0.0, description="decay speed of the tanh model's friction peak (m/s)"
    )
    settle_s: float = Field(
        0.02,
        ge=0.0,
        description="time after coming to rest excluded from the stick-speed figure (s)",
    )


class PlantConfig(_Model):
    """The bench plant: which transmission, and the cycle it is stepped with."""

    transmission_file: str | None = Field(
        None,
        description="transmission description (TOML), relative to this file; "
        "default: the built-in 9G-TRONIC (configs/at_9speed.toml)",
    )
    cycle_s: float = Field(
        1e-3, gt=0.0, le=0.1, description="plant cycle (s), a whole number of solver steps"
    )


class InputDynoConfig(_Model):
    """Input machine in torque control."""

    inertia_kg_m2: float = Field(0.15, gt=0.0, description="rotor inertia (kg*m^2)")
    torque_max_nm: float = Field(400.0, gt=0.0, description="torque limit (N*m)")
    speed_max_rad_s: float = Field(700.0, gt=0.0, description="speed limit (rad/s)")
    speed_limiter_nm_s_rad: float = Field(
        20.0, gt=0.0, description="gain of the speed limiter (N*m*s/rad)"
    )
    torque_time_constant_s: float = Field(
        2e-3, gt=0.0, description="first-order torque response (s)"
    )


class OutputDynoConfig(_Model):
    """Output machine in speed control."""

    inertia_kg_m2: float = Field(1.0, gt=0.0, description="rotor inertia (kg*m^2)")
    torque_max_nm: float = Field(3000.0, gt=0.0, description="torque limit (N*m)")
    kp_nm_s_rad: float = Field(60.0, gt=0.0, description="speed PI gain (N*m*s/rad)")
    ti_s: float = Field(0.1, gt=0.0, description="speed PI integral time (s)")
    torque_time_constant_s: float = Field(
        2e-3, gt=0.0, description="first-order torque response (s)"
    )


class DynosConfig(_Model):
    """The two dynamometers."""

    input: InputDynoConfig = Field(InputDynoConfig(), description="input machine")
    output: OutputDynoConfig = Field(OutputDynoConfig(), description="output machine")


class BenchConfig(_Model):
    """Whole configuration file (``configs/default.toml``)."""

    plant: PlantConfig = Field(PlantConfig(), description="bench plant")
    dynos: DynosConfig = Field(DynosConfig(), description="dynamometers")
    runtime: RuntimeConfig = Field(RuntimeConfig(), description="fixed-cycle runtime")
    telemetry: TelemetryConfig = Field(TelemetryConfig(), description="ZeroMQ telemetry")
    control: ControlConfig = Field(ControlConfig(), description="ZeroMQ control")
    start: StartConfig = Field(StartConfig(), description="plant inputs at start-up")
    can: CanConfig = Field(CanConfig(), description="CAN bus of the TCU")
    socketcand: SocketcandConfig = Field(SocketcandConfig(), description="CAN over TCP")
    uds: UdsConfig = Field(UdsConfig(), description="UDS diagnostics")
    tcu: TcuConfig = Field(TcuConfig(), description="TCU calibration and identification")
    plc: PlcConfig = Field(PlcConfig(), description="bench PLC")
    modbus: ModbusConfig = Field(ModbusConfig(), description="Modbus/TCP server of the PLC")
    opcua: OpcUaConfig = Field(OpcUaConfig(), description="OPC UA server of the PLC")
    s7: S7Config = Field(S7Config(), description="S7 (ISO-on-TCP) server of the PLC")
    uut: UutConfig = Field(UutConfig(), description="unit under test: defects")
    record: RecordConfig = Field(RecordConfig(), description="recording of a run")
    faults: FaultsConfig = Field(FaultsConfig(), description="communication faults")
    sensors: SensorsConfig = Field(SensorsConfig(), description="speed sensors and encoders")
    doip: DoipConfig = Field(DoipConfig(), description="UDS over DoIP (ISO 13400-2)")
    hmi: HmiConfig = Field(HmiConfig(), description="web HMI (HTTP and WebSocket)")

    solver: SolverConfig = Field(SolverConfig(), description="plant solver")
    actuator: ActuatorConfig = Field(ActuatorConfig(), description="clutch actuator")
    friction: KpkiConfig = Field(KpkiConfig(), description="kpki friction parameters")
    friction_benchmark: FrictionBenchmarkConfig = Field(
        FrictionBenchmarkConfig(), description="mass-spring friction experiment"
    )
    park_lock: ParkLockConfig = Field(ParkLockConfig(), description="park lock on the output")

    oil: OilConfig = Field(OilConfig(), description="oil temperature and viscosity")
    drag: DragConfig = Field(DragConfig(), description="drag of open elements")
    losses: LossesConfig = Field(LossesConfig(), description="mesh, spin and pump losses")
    supply: SupplyConfig = Field(SupplyConfig(), description="hydraulic supply")
    shafts: ShaftsConfig = Field(ShaftsConfig(), description="shaft compliance")
    friction_characteristic: FrictionCharacteristicConfig = Field(
        FrictionCharacteristicConfig(), description="mu(slip, temperature)"
    )
