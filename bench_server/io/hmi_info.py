"""The HMI's static facts of a run (``GET /api/info``): elements, limits, tag map, DBC, defects.

Built once when the HMI opens, from the configuration and the station (or its mirror in the
split mode); nothing here changes while the bench runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from bench_server import __version__
from bench_server.config import faults as fault_config
from bench_server.core.signals import unit_of
from bench_server.station.facts import STATUS_BITS, defect_kinds

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.core.image import Tag

_TABLE = {"coil": "coil", "discrete_input": "di", "holding": "hr", "input": "ir"}
_S7_TYPE = {"bool": "BOOL", "int16": "INT", "uint16": "WORD", "int32": "DINT", "float32": "REAL"}


def tag_row(tag: Tag) -> dict[str, Any]:
    """Return one row of the tag-map table."""
    return {
        "name": tag.name,
        "kind": "command" if tag.writable else "value",
        "type": _S7_TYPE.get(str(tag.dtype), str(tag.dtype)),
        "unit": unit_of(tag.name),
        "writable": tag.writable,
        "modbus": f"{_TABLE.get(str(tag.table), str(tag.table))} {tag.address}",
        "s7": tag.s7,
        "opcua": f"s={tag.name}",
        "scale": tag.scale,
        "min": tag.minimum,
        "max": tag.maximum,
    }


def _signal_row(s: Any) -> dict[str, Any]:
    return {
        "name": s.name, "start": s.start, "length": s.length, "byte_order": s.byte_order,
        "scale": s.scale, "offset": s.offset, "min": s.minimum, "max": s.maximum,
        "unit": s.unit or "",
    }  # fmt: skip


def dbc_rows(db: Any) -> list[dict[str, Any]]:
    """Return the messages of a cantools database, each with its signals."""
    return [_message_row(m) for m in sorted(db.messages, key=lambda m: m.frame_id)]


def _message_row(m: Any) -> dict[str, Any]:
    return {
        "name": m.name, "id": f"0x{m.frame_id:03X}", "dlc": m.length, "cycle_ms": m.cycle_time,
        "senders": list(m.senders), "signals": [_signal_row(s) for s in m.signals],
    }  # fmt: skip


def info(cfg: BenchConfig, station: Any, endpoints: dict[str, str]) -> dict[str, Any]:
    """Return the ``GET /api/info`` document of this run."""
    train = station.params.train
    plc = cfg.plc
    image = station.image
    matrix = station.matrix
    by_endpoint = {k: list(v) for k, v in fault_config.KINDS.items()}
    return {
        "version": __version__,
        "cycle_hz": round(1.0 / station.params.cycle_s, 6),
        "rate_hz": cfg.hmi.rate_hz,
        "elements": list(train.element_names),
        "shafts": list(train.shaft_names),
        "status_bits": STATUS_BITS,
        "limits": {
            "max_input_speed_rad_s": plc.max_input_speed_rad_s,
            "max_output_speed_rad_s": plc.max_output_speed_rad_s,
            "max_input_torque_nm": plc.max_input_torque_nm,
            "max_output_torque_nm": plc.max_output_torque_nm,
            "max_oil_temperature_c": plc.max_oil_temperature_c,
            "heartbeat_timeout_s": plc.heartbeat_timeout_s,
        },
        "tags": [tag_row(t) for t in image.tags.values()] if image is not None else [],
        "opcua_namespace": cfg.opcua.namespace_uri if cfg.opcua.enabled else None,
        "dbc": dbc_rows(matrix.db) if matrix is not None else [],
        "defects": defect_kinds(tuple(train.element_names)),
        "comm_faults": {
            "enabled": cfg.faults.enabled,
            "endpoints": list(by_endpoint),
            "kinds": sorted({k for v in by_endpoint.values() for k in v}),
            "by_endpoint": by_endpoint,
        },
        "endpoints": endpoints,
        "token_required": True,
    }
