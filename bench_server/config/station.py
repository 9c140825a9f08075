"""From configuration to the station's parts.

TCU, UDS and PLC parameters, the tag map, the CAN matrix, UUT defects and the signal catalog.

Everything here runs once at start-up and raises :class:`ConfigError` naming the file, the
field and the reason; the station itself (:mod:`bench_server.station`) never reads the
configuration.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench_server.config.plc import load_tag_map
from bench_server.config.sensors import sensing_params
from bench_server.core.errors import ConfigError
from bench_server.core.image import LIMITS, DType, ProcessImage, Tag
from bench_server.core.signals import Catalog, Signal, unit_of
from bench_server.ecu.tcu import TcuParams
from bench_server.ecu.uds.server import UdsParams
from bench_server.io.can_e2e import E2ESettings
from bench_server.io.can_matrix import CanMatrix, MatrixError
from bench_server.plant.defects import WHEEL_KINDS, Defect
from bench_server.plc.program import INPUT_NAMES, VALUE_NAMES, PlcInputs, PlcParams
from bench_server.station.parts import StartState, StationParts, plant_value_names

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

#: the built-in CAN database
DEFAULT_DBC = Path(__file__).with_name("data") / "tcu_eol.dbc"

#: TCU values the CAN matrix may receive (commands) and send (per element where ``.*``)
RX_NAMES = ("pressure_bar.*", "pump_enable", "eol_mode", "park_request")
TX_NAMES = (
    "w_in_rpm", "w_out_rpm", "w_int_rpm", "gear", "pump", "command_timeout", "eol_mode",
    "session", "dtc_count", "pressure_bar.*", "state.*", "park_state", "park_engaged",
    "park_ratchets",
)  # fmt: skip


def tcu_params(cfg: BenchConfig, params: BenchParams) -> TcuParams:
    """Return the TCU's parameters: its transmission, valve calibration and ``[tcu]``."""
    tr, tc = params.train, cfg.tcu
    act = params.elements[0].actuator
    return TcuParams(
        elements=tr.element_names,
        gears={g: v.elements for g, v in tr.gears.items()},
        ratios={g: float(v.ratio) for g, v in tr.gears.items()},
        calib_pressure_bar=act.valve.y,
        calib_current_ma=act.valve.x,
        max_pressure_command_bar=max(act.valve.y),
        command_timeout_s=tc.command_timeout_s,
        ratio_tolerance=tc.ratio_tolerance,
        pressure_tolerance_bar=tc.pressure_tolerance_bar,
        fault_time_s=tc.fault_time_s,
        vin=tc.vin,
        serial=tc.serial,
    )


def uds_params(cfg: BenchConfig) -> UdsParams:
    """Return the UDS server's timing and security parameters from ``[uds]``."""
    u = cfg.uds
    return UdsParams(
        p2_ms=u.p2_ms, p2_star_ms=u.p2_star_ms, s3_timeout_s=u.s3_timeout_s,
        key_mask=u.key_mask, pending_interval_s=min(2.0, u.p2_star_ms / 2000.0),
    )  # fmt: skip


def plc_params(cfg: BenchConfig) -> PlcParams:
    """Return the PLC program's parameters from ``[plc]``."""
    pc = cfg.plc
    fields = (f for f in PlcParams.__dataclass_fields__ if f != "heartbeat_on_first_change")
    return PlcParams(
        **{f: getattr(pc, f) for f in fields},
        heartbeat_on_first_change=pc.heartbeat_arm == "first_change",
    )


def start_state(cfg: BenchConfig) -> StartState:
    """Return the ``[start]`` section as the station takes it."""
    st = cfg.start
    return StartState(
        st.gear, st.output_speed_rad_s, st.hold_pressure_bar, st.pump_on, st.drives_enabled,
        st.input_torque_nm,
    )  # fmt: skip


def _command_range(name: str, tags: dict[str, Tag]) -> tuple[float | None, float | None]:
    """Return a PLC command's range: what its tag accepts (its range within what its type holds)."""
    tag = tags.get(name)
    if tag is None or tag.dtype in (DType.BOOL, DType.FLOAT32):
        return (tag.minimum, tag.maximum) if tag is not None else (None, None)
    lo, hi = (v * tag.scale for v in LIMITS[tag.dtype])
    lo, hi = min(lo, hi), max(lo, hi)
    if tag.minimum is not None:
        lo = max(lo, tag.minimum)
    if tag.maximum is not None:
        hi = min(hi, tag.maximum)
    return lo, hi


def build_catalog(params: BenchParams, tags: list[Tag]) -> Catalog:
    """Every signal of the station, with the tag map's ranges on the PLC's commands."""
    by_name = {t.name: t for t in tags}
    names = params.train.element_names
    sigs: list[Signal] = []
    for n in INPUT_NAMES:
        kind = PlcInputs.__dataclass_fields__[n].type
        lo, hi = _command_range(n, by_name) if kind != "bool" else (None, None)
        sigs.append(Signal(n, "plc", str(kind), unit_of(n), True, lo, hi))
    sigs += [Signal(n, "plc", "float", unit_of(n)) for n in VALUE_NAMES]
    sigs += [Signal(n, "plant", "float", unit_of(n)) for n in plant_value_names(params)]
    top = max(params.elements[0].actuator.valve.y)
    sigs += [Signal(f"pressure_bar.{n}", "tcu.command", "float", "bar", True, 0.0, top)
             for n in names]  # fmt: skip
    sigs += [
        Signal("pump_enable", "tcu.command", "bool", "", True),
        Signal("eol_mode", "tcu.command", "int", "", True, 0.0, 255.0),
        Signal("park_request", "tcu.command", "bool", "", True),
        Signal("gear", "tcu.command", "enum", "", True, choices=("none", *params.train.gears)),
    ]
    tx = [t for t in TX_NAMES if not t.endswith(".*")]
    tx += [f"{stem[:-2]}.{n}" for stem in TX_NAMES if stem.endswith(".*") for n in names]
    sigs += [Signal(n, "tcu", "float", unit_of(n)) for n in tx]
    return Catalog(tuple(sigs))


def check_defects(cfg: BenchConfig, params: BenchParams) -> list[Defect]:
    """Return the configured UUT defects, checked against the transmission.

    :raises ConfigError: naming ``uut.defects.<i>`` and the reason.
    """
    out = []
    for i, d in enumerate(cfg.uut.defects):
        if d.kind in WHEEL_KINDS and not cfg.sensors.enabled:
            raise ConfigError(
                "configuration", f"uut.defects.{i}", f"{d.kind} needs [sensors] enabled = true"
            )
        try:
            out.append(Defect(d.kind, d.element, d.factor).checked(params.train.element_names))
        except ValueError as err:
            raise ConfigError("configuration", f"uut.defects.{i}", str(err)) from err
    return out


def tag_map(cfg: BenchConfig, config_path: str | None) -> tuple[list[Tag], str]:
    """Load the configured tag map; return its tags and where they came from."""
    file = cfg.plc.tag_map_file
    path = None
    if file is not None:
        path = (Path(config_path).parent if config_path else Path.cwd()) / file
    return load_tag_map(path), str(path) if path is not None else "built-in plc_modbus.toml"


def build_image(
    cfg: BenchConfig, config_path: str | None, params: BenchParams
) -> tuple[ProcessImage, list[Tag]]:
    """Load the tag map and resolve its names against the catalog (PLC and plant values).

    :raises ConfigError: naming the file, the tag and the reason.
    """
    tags, where = tag_map(cfg, config_path)
    catalog = build_catalog(params, tags)
    for t in tags:
        sig = catalog.find(t.name, ("plc", "plant"))
        if sig is None:
            raise ConfigError(
                where,
                f"tags.{t.name}",
                "not a PLC command or value; commands: "
                f"{', '.join(INPUT_NAMES)}; values: {', '.join(VALUE_NAMES)}, "
                "loss_power_w, sim_time_s, pressure_bar.<element>, slip_rad_s.<element>, "
                "element_torque_nm.<element>, shaft_speed_rad_s.<shaft>, park_torque_nm, "
                "park_engaged, park_ratchet_count",
            )
        if t.writable and not sig.writable:
            raise ConfigError(where, f"tags.{t.name}", "an actual value cannot be writable")
    return ProcessImage(tags), tags


def build_matrix(cfg: BenchConfig, params: BenchParams, config_path: str | None) -> CanMatrix:
    """Load the DBC and resolve the signal mapping against the catalog's TCU values.

    :raises ConfigError: naming the field (``can.matrix.rx.<name>``, ...) and the reason.
    """
    mc = cfg.can.matrix
    names = params.train.element_names
    if mc.dbc_file is None:
        path = DEFAULT_DBC
    else:
        path = (Path(config_path).parent if config_path else Path.cwd()) / mc.dbc_file
    catalog = build_catalog(params, [])
    for side, mapping, owner in (("rx", mc.rx, "tcu.command"), ("tx", mc.tx, "tcu")):
        for name in mapping:
            sig = catalog.find(name, (owner,))
            if sig is None or (name == "gear" and side == "rx"):
                raise ConfigError("configuration", f"can.matrix.{side}.{name}", "unknown TCU value")
    for n in names:
        if f"pressure_bar.{n}" not in mc.rx:
            raise ConfigError("configuration", f"can.matrix.rx.pressure_bar.{n}", "missing")
    try:
        e2e = {
            name: E2ESettings(e.profile, e.data_id, e.max_delta_counter)
            for name, e in mc.e2e.items()
        }
        return CanMatrix(
            path, mc.rx, mc.tx, mc.counter_signal, mc.checksum_signal,
            mc.checksum != "none", mc.timeout_cycles, mc.max_delta_counter, e2e,
        )  # fmt: skip
    except MatrixError as err:
        field = "can.matrix.e2e" if str(err).startswith("e2e") else "can.matrix"
        raise ConfigError(str(path), field, str(err)) from err


def _check_names(cfg: BenchConfig, params: BenchParams) -> None:
    """Refuse a ``[start]`` gear or a speed-sensor shaft the transmission does not have."""
    tr = params.train
    gear = cfg.start.gear
    if gear is not None and gear not in tr.gears:
        raise ConfigError(
            "configuration", "start.gear", f"unknown gear {gear!r}; gears: {', '.join(tr.gears)}"
        )
    shaft = cfg.tcu.intermediate_shaft
    if shaft not in tr.shaft_names:
        raise ConfigError(
            "configuration",
            "tcu.intermediate_shaft",
            f"unknown shaft {shaft!r}; shafts: {', '.join(tr.shaft_names)}",
        )


def station_parts(
    cfg: BenchConfig,
    params: BenchParams,
    plant: Any,
    config_path: str | None = None,
    matrix: CanMatrix | None = None,
    image: bool = False,
) -> StationParts:
    """Everything a :class:`~bench_server.station.Station` is made of, from configuration.

    :param image: build the process image (the fieldbus endpoints serve it).
    :raises ConfigError: naming the file, the field and the reason.
    """
    _check_names(cfg, params)
    img, tags = build_image(cfg, config_path, params)
    return StationParts(
        params=params,
        plant=plant,
        tcu=tcu_params(cfg, params),
        uds=uds_params(cfg),
        plc=plc_params(cfg),
        start=start_state(cfg),
        catalog=build_catalog(params, tags),
        intermediate_shaft=cfg.tcu.intermediate_shaft,
        matrix=matrix,
        image=img if image else None,
        defects=tuple(check_defects(cfg, params)),
        sensing=sensing_params(cfg),
    )
