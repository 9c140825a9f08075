"""The test plan: where the bench is, the design data, and the limits of every procedure (TOML)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Modbus(_M):
    """The bench PLC's Modbus/TCP server."""

    host: str = "127.0.0.1"
    port: int = 5020
    unit_id: int = 1
    #: tries per request: a lost connection is reopened and the request sent again (reads
    #: and absolute writes only: every request of the automation is idempotent)
    attempts: int = Field(3, ge=1)
    #: wait before the first retry, doubled before each further one (s); the heartbeat waits
    #: too, so ``backoff_s * (2**(attempts - 1) - 1)`` must stay well below the watchdog's 1 s
    backoff_s: float = Field(0.05, ge=0.0)


class S7(_M):
    """The bench PLC's S7 server (ISO-on-TCP), used instead of Modbus with ``plc = "s7"``."""

    host: str = "127.0.0.1"
    port: int = 102
    rack: int = 0
    slot: int = 1
    #: tries per request, as for Modbus (every request of the automation is idempotent)
    attempts: int = Field(3, ge=1)
    backoff_s: float = Field(0.05, ge=0.0)


class Can(_M):
    """The CAN bus and the command/status frames of the DBC."""

    interface: str = "socketcand"
    channel: str = "vcan0"
    host: str = "127.0.0.1"
    port: int = 29536
    command_period_s: float = Field(0.01, gt=0.0)
    commands: dict[str, str] = Field(description="element -> Message.Signal of its command")
    pump_signal: str = "EOL_Cmd_B.PumpEnable"
    status_messages: tuple[str, ...] = ("TCU_Speeds", "TCU_Pressures_A", "TCU_Pressures_B")


class Uds(_M):
    """UDS addressing, timing and the security key mask."""

    request_id: int = 0x7E1
    response_id: int = 0x7E9
    key_mask: int = 0x5A3C96E1
    p2_timeout_s: float = 2.0
    p2_star_timeout_s: float = 20.0
    #: udsoncan's overall bound per request, 0x78 pendings included (its default, 5 s)
    request_timeout_s: float = Field(5.0, gt=0.0)
    #: retries of an idempotent request whose response did not come (P2 or P2* timeout);
    #: non-idempotent requests are never retried (docs/automation.md)
    retries: int = Field(2, ge=0)
    #: how UDS reaches the TCU: ISO-TP on the CAN bus, or DoIP (ISO 13400-2) over TCP
    transport: Literal["can", "doip"] = "can"
    doip_host: str = "127.0.0.1"
    doip_port: int = 13400
    #: the TCU's DoIP logical address, and the tester's source address (0x0E00-0x0FFF)
    doip_address: int = 0x07E1
    tester_address: int = 0x0E00


class Init(_M):
    """Operating point of the bench for the procedures."""

    gear: str = "3"
    hold_bar: float = 12.0
    output_speed_rad_s: float = 100.0
    input_torque_nm: float = 50.0
    speed_tolerance_rad_s: float = 2.0
    settle_s: float = 0.5
    timeout_s: float = 10.0


class RatioCheck(_M):
    """Ratio and pressure check per gear."""

    gears: tuple[str, ...]
    hold_bar: float = 12.0
    settle_s: float = 1.2
    sample_s: float = 0.2
    steady_timeout_s: float = 5.0
    tolerance: float = 0.002
    pressure_tolerance_bar: float = 0.5


class PlateauCheck(_M):
    """Return-spring plateau limits (UDS routine 0x0202)."""

    elements: tuple[str, ...]
    apply_bar: tuple[float, float]
    apply_slope_bar_s: tuple[float, float]
    release_bar: tuple[float, float]
    release_slope_bar_s: tuple[float, float]


class OverlapUpshift(_M):
    """Overlapping upshift (UDS routine 0x0201): synchronisation time and strain limits."""

    from_gear: str = "3"
    to_gear: str = "4"
    tau_ms: int = 250
    sync_time_ms: tuple[float, float]
    max_torque_dip_nm: float
    max_torque_peak_nm: float
    #: the off-going element's strain: how long it holds while the on-coming one presses
    max_tie_up_ms: float
    #: the on-coming element presses its discs at or above this (automation/strain.py)
    tie_up_contact_bar: float = Field(1.7, gt=0.0)


class OverlapUpshiftTimed(_M):
    """Overlapping upshift timed by the automation: pressures over CAN, tau by its own sleep.

    A limit left out is the ``[overlap_upshift]`` one (the same verdicts as the routine's).
    """

    from_gear: str = "3"
    to_gear: str = "4"
    tau_ms: int = Field(250, ge=0, le=5000)
    #: the from-gear's elements before the shift, and the on-coming one after synchronisation
    hold_bar: float = Field(12.0, gt=0.0, le=16.0)
    #: the on-coming element's pressure from the shift's start to synchronisation
    shift_bar: float = Field(6.0, gt=0.0, le=16.0)
    #: the on-coming element goes to ``hold_bar`` this long after synchronisation
    adjust_delay_s: float = Field(0.1, ge=0.0)
    #: synchronised: |w_in / w_out - R_to| within this fraction of R_to, after the release
    sync_tolerance: float = Field(0.005, gt=0.0)
    #: no synchronisation this long after the on-coming element's frame: a failed shift
    timeout_s: float = Field(3.0, gt=0.0)
    #: the realised tau (between the two frames' sending) within tau_ms +- this
    tau_tolerance_ms: float = Field(20.0, gt=0.0)
    sync_time_ms: tuple[float, float] | None = None
    max_torque_dip_nm: float | None = None
    max_torque_peak_nm: float | None = None
    max_tie_up_ms: float | None = None
    tie_up_contact_bar: float | None = Field(None, gt=0.0)


class LoadReversal(_M):
    """Drive/coast torque reversal at reduced pressure."""

    gear: str = "3"
    hold_bar: float = 6.0
    torque_nm: float = 185.0
    settle_s: float = 0.6
    sample_s: float = 0.2
    tolerance: float = 0.002


class SpeedSensors(_M):
    """The TCU's speed sensors against the bench."""

    gear: str = "3"
    w_int_per_w_out: float
    tolerance: float = 0.01
    settle_s: float = 1.0
    max_age_s: float = 0.5


class OilCheck(_M):
    """Oil temperature precondition: the conditioning's set point and the window to wait for."""

    set_point_c: float = 80.0
    window_c: tuple[float, float] = (75.0, 85.0)
    timeout_s: float = 30.0


class DragTest(_M):
    """Drag torque per gear: input torque 0, output speed-controlled, the losses it takes."""

    input_speed_rad_s: float = 150.0
    settle_s: float = 1.2
    sample_s: float = 0.3
    max_input_torque_nm: dict[str, float] = Field(
        default_factory=dict, description="gear -> largest input-referred drag torque (N*m)"
    )


class PumpCheck(_M):
    """The mechanical pump alone (electric pump off) at a low input speed: line pressure."""

    gear: str = "3"
    input_speed_rad_s: float = 50.0
    settle_s: float = 1.0
    min_line_bar: float = 15.0


class ParkLock(_M):
    """Park lock: engage at crawl speed, hold, release under load, no lock above ratcheting."""

    crawl_rad_s: float = 6.0
    hold_push_rad_s: float = 0.5
    hold_s: float = 2.5
    min_hold_nm: float = 600.0
    max_hold_speed_rad_s: float = 0.2
    ratchet_rad_s: float = 20.0
    timeout_ms: int = 1500


class Plan(_M):
    """A whole test plan."""

    name: str
    dbc_file: str
    elements: tuple[str, ...]
    gears: dict[str, tuple[str, ...]]
    ratios: dict[str, float]
    procedures: tuple[str, ...]
    #: the PLC's protocol: Modbus/TCP (``[modbus]``) or S7 (``[s7]``)
    plc: Literal["modbus", "s7"] = "modbus"
    modbus: Modbus = Modbus()
    s7: S7 = S7()
    can: Can
    uds: Uds = Uds()
    init: Init = Init()
    ratio_check: RatioCheck
    plateau_check: PlateauCheck
    overlap_upshift: OverlapUpshift
    overlap_upshift_timed: OverlapUpshiftTimed = OverlapUpshiftTimed()
    load_reversal: LoadReversal = LoadReversal()
    speed_sensors: SpeedSensors
    oil_check: OilCheck = OilCheck()
    drag_test: DragTest = DragTest()
    pump_check: PumpCheck = PumpCheck()
    park_lock: ParkLock = ParkLock()


class PlanError(ValueError):
    """A plan that cannot be used; the message names the file and the field."""


def _merge(base: dict[str, object], top: dict[str, object]) -> dict[str, object]:
    out = dict(base)
    for k, v in top.items():
        b = out.get(k)
        out[k] = _merge(b, v) if isinstance(b, dict) and isinstance(v, dict) else v
    return out


def _read(path: Path, depth: int = 0) -> dict[str, object]:
    """Read a plan file; with ``extends = "other.toml"`` it starts from that plan."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise PlanError(f"{path}: {err}") from err
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or depth > 4:
        raise PlanError(f"{path}: extends: a plan file name (at most 4 levels)")
    return _merge(_read(path.parent / base, depth + 1), data)


def load_plan(path: str | Path, **overrides: object) -> Plan:
    """Read a plan; ``dbc_file`` is relative to the plan file.

    :param overrides: dotted ``section.field`` values that replace the file's (CLI options).
    :raises PlanError: naming the file, the field and the reason.
    """
    path = Path(path)
    data: dict[str, Any] = _read(path)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        node = data
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    data["dbc_file"] = str((path.parent / data.get("dbc_file", "")).resolve())
    try:
        plan = Plan.model_validate(data)
    except ValidationError as err:
        e = err.errors()[0]
        field = ".".join(str(x) for x in e["loc"])
        raise PlanError(f"{path}: {field}: {e['msg']}") from err
    unknown = [p for p in plan.procedures if p not in PROCEDURE_NAMES]
    if unknown:
        raise PlanError(f"{path}: procedures: unknown {unknown}; known: {list(PROCEDURE_NAMES)}")
    return plan


PROCEDURE_NAMES = (
    "init", "oil_check", "ratio_check", "pressure_check", "plateau_check", "overlap_upshift",
    "overlap_upshift_timed", "load_reversal", "speed_sensors", "drag_test", "pump_check",
    "park_lock",
)  # fmt: skip
