"""Pydantic models of the server sections: runtime cycle, real-time options, ZeroMQ, start state."""

from __future__ import annotations

from typing import Annotated, Literal, Self, get_args

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

from bench_server.core.errors import BenchValueError

#: plant signals the telemetry can publish (names of ``PlantOutputs`` fields)
Signal = Literal[
    "w_in_rad_s",
    "w_out_rad_s",
    "t_in_nm",
    "t_out_nm",
    "pressures_bar",
    "actuator_states",
    "slip_rad_s",
    "element_torque_nm",
    "shaft_speeds_rad_s",
    "loss_power_w",
    "park_torque_nm",
    "park_engaged",
    "park_ratchet_count",
    "oil_temperature_c",
    "line_pressure_bar",
    "w_dyno_in_rad_s",
    "w_dyno_out_rad_s",
]
SIGNALS: tuple[str, ...] = get_args(Signal)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RealtimeConfig(_Model):
    """Real-time options; each reports at start-up whether it took effect."""

    fifo_priority: int = Field(0, ge=0, le=99, description="SCHED_FIFO priority; 0 = SCHED_OTHER")
    cpus: Annotated[tuple[Annotated[int, Field(ge=0)], ...], Strict(False)] = Field(
        (), description="CPUs to pin the process to; empty = no pinning"
    )
    own_cpu: bool = Field(
        True,
        description="split mode with cpus empty: the endpoint process keeps off the last CPU, "
        "which stays free for the cycle (with two or more)",
    )
    mlock: bool = Field(False, description="mlockall(MCL_CURRENT | MCL_FUTURE)")
    timer_slack_ns: int = Field(
        0, ge=0, le=50_000, description="PR_SET_TIMERSLACK in ns; 0 = kernel default"
    )
    cpu_dma_latency: bool = Field(
        True, description="hold /dev/cpu_dma_latency at 0 while running (where permitted)"
    )
    spin_margin_s: float = Field(
        0.0, ge=0.0, le=5e-4, description="busy-wait this long before each deadline (FIFO only)"
    )
    event_loop: Literal["uvloop", "asyncio"] = Field(
        "uvloop", description="event loop; uvloop falls back to asyncio if missing (reported)"
    )


class RuntimeConfig(_Model):
    """The fixed cycle (its period is ``plant.cycle_s``)."""

    phase_s: float = Field(
        5e-4, ge=0.0, description="offset of the deadline grid in the period (off kernel ticks)"
    )
    max_catch_up: int = Field(
        100,
        ge=0,
        le=1000,
        description="late cycles run back to back before skipping (100: a 100 ms stall)",
    )
    duration_s: float = Field(0.0, ge=0.0, description="stop after this long; 0 = until stopped")
    processes: Literal["split", "single"] = Field(
        "split",
        description="split: the cycle in its own process, the endpoints in another; "
        "single: everything on one event loop (tests, sweeps, a virtual CAN bus shared in-process)",
    )
    timing_log: str | None = Field(
        "timing.bstl", description="per-cycle timing log (binary); null = none"
    )
    timing_log_max_bytes: int | None = Field(
        64 * 1024 * 1024,
        ge=4096,
        description="start a new timing log file before one exceeds this size; null = no limit",
    )
    timing_log_max_s: float | None = Field(
        None, gt=0.0, description="start a new timing log file after this many s; null = none"
    )
    timing_log_keep: int = Field(
        8, ge=0, le=10_000, description="rotated timing log files kept (.1 newest); the oldest go"
    )
    realtime: RealtimeConfig = Field(RealtimeConfig(), description="real-time options")


class TelemetryConfig(_Model):
    """ZeroMQ PUB of timing and plant signals."""

    enabled: bool = Field(True, description="publish telemetry")
    endpoint: str = Field("tcp://127.0.0.1:5556", description="PUB bind address (loopback)")
    decimation: int = Field(
        10, ge=1, le=100_000, description="publish plant signals every N cycles"
    )
    timing_batch: int = Field(10, ge=1, le=10_000, description="timing records per message")
    signals: Annotated[tuple[Signal, ...], Strict(False)] = Field(
        ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm", "pressures_bar", "actuator_states"),
        description="plant signals in each plant message",
    )
    sndhwm: int = Field(1000, ge=1, description="send high-water mark (messages)")


class ControlConfig(_Model):
    """ZeroMQ REP control socket."""

    enabled: bool = Field(True, description="accept control requests")
    endpoint: str = Field("tcp://127.0.0.1:5557", description="REP bind address (loopback)")
    reply_timeout_s: float = Field(
        1.0, gt=0.0, description="longest wait for the cycle to apply a request"
    )


class StartConfig(_Model):
    """Plant inputs at start-up (until the PLC and ECU drive them; set_param changes them)."""

    gear: str | None = Field("3", description="gear engaged at start; null = all open, at rest")
    hold_pressure_bar: float = Field(
        12.0, gt=0.0, description="pressure of the engaged elements (bar)"
    )
    output_speed_rad_s: float = Field(100.0, description="output machine speed set point")
    input_torque_nm: float = Field(50.0, description="input machine torque set point")
    drives_enabled: bool = Field(True, description="dynamometers enabled")
    pump_on: bool = Field(True, description="oil pump active")

    @model_validator(mode="after")
    def _speed(self) -> Self:
        if abs(self.output_speed_rad_s) > 1000.0:
            raise BenchValueError("output_speed_rad_s beyond 1000 rad/s")
        return self


ELEMENTS = ("B08", "B05", "B06", "K81", "K38", "K27")


def _default_rx() -> dict[str, str]:
    msg = {"B08": "EOL_Cmd_A", "B05": "EOL_Cmd_A", "B06": "EOL_Cmd_A"}
    out = {f"pressure_bar.{e}": f"{msg.get(e, 'EOL_Cmd_B')}.PCmd_{e}" for e in ELEMENTS}
    return out | {
        "pump_enable": "EOL_Cmd_B.PumpEnable",
        "eol_mode": "EOL_Cmd_A.EolModeReq",
        "park_request": "EOL_Cmd_B.ParkReq",
    }


def _default_tx() -> dict[str, str]:
    out = {
        "w_in_rpm": "TCU_Speeds.W_In",
        "w_out_rpm": "TCU_Speeds.W_Out",
        "w_int_rpm": "TCU_Speeds.W_Int",
        "gear": "TCU_Speeds.Gear",
        "pump": "TCU_Pressures_A.Pump",
        "command_timeout": "TCU_Pressures_B.CmdTimeout",
        "eol_mode": "TCU_Status.EolMode",
        "session": "TCU_Status.Session",
        "dtc_count": "TCU_Status.DtcCount",
        "park_state": "TCU_Status.ParkState",
        "park_engaged": "TCU_Status.ParkEngaged",
        "park_ratchets": "TCU_Status.ParkRatchets",
    }
    for e in ELEMENTS:
        msg = "TCU_Pressures_A" if e in ("B08", "B05", "B06") else "TCU_Pressures_B"
        out[f"pressure_bar.{e}"] = f"{msg}.P_{e}"
        out[f"state.{e}"] = f"{msg}.St_{e}"
    return out


class CanE2EConfig(_Model):
    """End-to-end protection of one message (``[can.matrix.e2e.<Message>]``, docs/protocols.md)."""

    profile: Literal["crc8_sae_j1850", "autosar_p1", "none"] | None = Field(
        None,
        description="checksum profile: crc8_sae_j1850 (payload + id), autosar_p1 (data id + "
        "payload without the CRC byte) or none; default: [can.matrix] checksum",
    )
    data_id: int | None = Field(
        None, ge=0, le=0xFFFF, description="AUTOSAR data id (autosar_p1 only, required there)"
    )
    max_delta_counter: int | None = Field(
        None, ge=1, le=15, description="largest accepted alive-counter step; default: [can.matrix]"
    )

    @model_validator(mode="after")
    def _data_id(self) -> Self:
        if self.profile == "autosar_p1" and self.data_id is None:
            raise BenchValueError("data_id is required for profile autosar_p1")
        if self.profile != "autosar_p1" and self.data_id is not None:
            raise BenchValueError("data_id is only used by profile autosar_p1")
        return self


class CanMatrixConfig(_Model):
    """DBC and the mapping DBC signal <-> TCU value (swap in your own DBC here)."""

    dbc_file: str | None = Field(
        None, description="DBC, relative to the config file; default: built-in tcu_eol.dbc"
    )
    rx: dict[str, str] = Field(
        default_factory=_default_rx,
        description="TCU input -> 'Message.Signal' (pressure_bar.<element>, pump_enable, eol_mode, "
        "park_request)",
    )
    tx: dict[str, str] = Field(
        default_factory=_default_tx,
        description="TCU output -> 'Message.Signal' (w_in_rpm, w_out_rpm, w_int_rpm, gear, "
        "pressure_bar.<e>, state.<e>, pump, command_timeout, eol_mode, session, dtc_count, "
        "park_state, park_engaged, park_ratchets)",
    )
    counter_signal: str = Field("Alive", description="alive-counter signal of protected messages")
    checksum_signal: str = Field("Checksum", description="checksum signal of protected messages")
    checksum: Literal["crc8_sae_j1850", "none"] = Field(
        "crc8_sae_j1850", description="checksum algorithm"
    )
    timeout_cycles: float = Field(
        3.0, gt=0.0, description="a command message is stale after this many cycle times"
    )
    max_delta_counter: int = Field(
        15,
        ge=1,
        le=15,
        description="largest accepted alive-counter step (1 = no frame may be lost; 15 = any "
        "step but a repeat); a larger step is refused as a wrong sequence",
    )
    e2e: dict[str, CanE2EConfig] = Field(
        default_factory=dict, description="message name -> its own E2E profile, data id, step"
    )


class CanConfig(_Model):
    """The CAN bus of the TCU (python-can: interface and channel passed unchanged)."""

    enabled: bool = Field(True, description="open the CAN bus")
    interface: str = Field(
        "virtual", description="python-can interface: socketcan on a real bench, virtual in-process"
    )
    channel: str = Field("vcan0", description="python-can channel, e.g. vcan0")
    rx_queue_frames: int = Field(4096, ge=16, le=1_000_000, description="receive queue bound")
    matrix: CanMatrixConfig = Field(CanMatrixConfig(), description="DBC and signal mapping")


class UdsConfig(_Model):
    """UDS diagnostics over ISO-TP."""

    request_id: int = Field(0x7E1, ge=0, le=0x7FF, description="physical request CAN id")
    response_id: int = Field(0x7E9, ge=0, le=0x7FF, description="response CAN id")
    key_mask: int = Field(
        0x5A3C96E1, ge=0, le=0xFFFFFFFF, description="security access: key = seed XOR key_mask"
    )
    s3_timeout_s: float = Field(5.0, gt=0.0, description="session timeout without a request")
    p2_ms: int = Field(50, ge=1, le=65535, description="P2 server (ms)")
    p2_star_ms: int = Field(5000, ge=10, le=655350, description="P2* server (ms)")
    stmin_ms: int = Field(0, ge=0, le=127, description="ISO-TP STmin we ask the tester for")
    blocksize: int = Field(8, ge=0, le=255, description="ISO-TP block size we ask for")


class TcuConfig(_Model):
    """TCU calibration and identification."""

    command_timeout_s: float = Field(0.03, gt=0.0, description="no command frame -> safe state")
    ratio_tolerance: float = Field(0.01, gt=0.0, description="relative ratio tolerance (DTC)")
    pressure_tolerance_bar: float = Field(1.5, gt=0.0, description="pressure DTC tolerance")
    fault_time_s: float = Field(0.5, gt=0.0, description="debounce of the DTCs")
    vin: str = Field("WDD2050001A000001", min_length=17, max_length=17, description="VIN (F190)")
    serial: str = Field("TCU725-000001", min_length=1, max_length=32, description="serial (F18C)")
    intermediate_shaft: str = Field("W3", description="shaft of the third speed sensor")


class SocketcandConfig(_Model):
    """socketcand-protocol bridge (TCP, raw mode, no UDP beacon)."""

    enabled: bool = Field(True, description="serve the CAN bus over the socketcand protocol")
    host: str = Field("127.0.0.1", description="bind address (loopback)")
    port: int = Field(29536, ge=0, le=65535, description="TCP port; 0 = any free port")


class PlcConfig(_Model):
    """The bench PLC: tag map, watchdog, ramps and interlock limits."""

    tag_map_file: str | None = Field(
        None, description="tag map TOML, relative to this file; null = built-in plc_modbus.toml"
    )
    heartbeat_timeout_s: float = Field(
        1.0, gt=0.0, le=60.0, description="the heartbeat tag must change within this time"
    )
    heartbeat_arm: Literal["first_change", "always"] = Field(
        "first_change",
        description="watch the heartbeat from its first change (a bench without automation "
        "keeps running) or always (no READY without a live heartbeat)",
    )
    speed_ramp_rad_s2: float = Field(200.0, gt=0.0, description="output speed set-point ramp")
    torque_ramp_nm_s: float = Field(1000.0, gt=0.0, description="input torque set-point ramp")
    stop_ramp_rad_s2: float = Field(400.0, gt=0.0, description="output speed ramp of a safe stop")
    zero_speed_rad_s: float = Field(1.0, gt=0.0, description="below this the drives switch off")
    max_input_speed_rad_s: float = Field(
        720.0, gt=0.0, description="input overspeed interlock (above the drive's own 700 limit)"
    )
    max_output_speed_rad_s: float = Field(600.0, gt=0.0, description="output overspeed interlock")
    max_input_torque_nm: float = Field(400.0, gt=0.0, description="input overtorque interlock")
    max_output_torque_nm: float = Field(3000.0, gt=0.0, description="output overtorque interlock")
    torque_debounce_s: float = Field(
        0.05, ge=0.0, description="overtorque must last this long to trip (shift peaks do not)"
    )
    max_oil_temperature_c: float = Field(120.0, description="oil temperature interlock (degC)")
    at_speed_tolerance_rad_s: float = Field(2.0, gt=0.0, description="'at speed' status band")


class ModbusConfig(_Model):
    """Modbus/TCP server of the PLC's tag map."""

    enabled: bool = Field(True, description="serve Modbus/TCP")
    host: str = Field("127.0.0.1", description="bind address (loopback)")
    port: int = Field(5020, ge=0, le=65535, description="TCP port; 0 = any free port")
    unit_id: int = Field(1, ge=1, le=247, description="unit (device) id answered")
    one_based: bool = Field(False, description="1-based addresses on the wire")


class OpcUaConfig(_Model):
    """OPC UA server of the same tag map."""

    enabled: bool = Field(True, description="serve OPC UA")
    endpoint: str = Field("opc.tcp://127.0.0.1:4840", description="endpoint URL (loopback)")
    namespace_uri: str = Field("urn:bench-server:plc", description="namespace of the tag nodes")


class S7Config(_Model):
    """S7 (ISO-on-TCP, RFC 1006) server of the same tag map, as a Siemens CPU's PUT/GET."""

    enabled: bool = Field(True, description="serve S7")
    host: str = Field("127.0.0.1", description="bind address (loopback)")
    port: int | None = Field(
        None,
        ge=0,
        le=65535,
        description="TCP port; null = 102 if it may bind it (root), else 1102; 0 = any",
    )
    max_connections: int = Field(
        256, ge=1, le=4096, description="connections served at once (one thread each)"
    )


class DefectConfig(_Model):
    """One defect of the unit under test (see ``bench_server/plant/defects.py``)."""

    kind: Literal[
        "wrong_return_spring", "weak_clutch", "slow_fill", "leaking_actuator",
        "speed_sensor_dropout", "sensor_missing_tooth", "sensor_wrong_teeth",
    ] = Field(description="what is wrong with the unit")  # fmt: skip
    element: str = Field(
        description="shift element (e.g. K81); for the speed sensor defects: input, output or "
        "intermediate"
    )
    factor: float | None = Field(
        None, gt=0.0, le=10.0, description="scale factor; null = the defect's default"
    )


class UutConfig(_Model):
    """The unit under test: a good transmission, or one with defects."""

    defects: Annotated[tuple[DefectConfig, ...], Strict(False)] = Field(
        (), description="defects present from the start (inject_fault adds more live)"
    )


class RecordConfig(_Model):
    """Recording of a run (``--record DIR``): plant signals to MF4, CAN traffic to BLF/ASC."""

    dir: str | None = Field(None, description="output folder; null = no recording")
    decimation: int = Field(1, ge=1, le=10_000, description="record every n-th cycle")
    signals: Annotated[tuple[Signal, ...], Strict(False)] = Field(
        ("w_in_rad_s", "w_out_rad_s", "t_in_nm", "t_out_nm", "pressures_bar", "actuator_states",
         "slip_rad_s", "loss_power_w"),
        description="plant signals; per-element ones become one channel per element",
    )  # fmt: skip
    inputs: bool = Field(
        True, description="also record the plant's inputs (valve commands, set points, flags)"
    )
    can: bool = Field(True, description="also record the CAN traffic (BLF and ASC)")
