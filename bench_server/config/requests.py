"""The control socket's requests, checked by pydantic.

JSON in, the station's plain request values (:mod:`bench_server.station.requests`) out.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from bench_server.config.faults import FaultConfig, fault_error
from bench_server.core.errors import BenchValueError
from bench_server.station import requests as station_requests

if TYPE_CHECKING:
    from bench_server.station.requests import Request


class _Req(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Status(_Req):
    """Report the server state."""

    cmd: Literal["status"]


class Pause(_Req):
    """Stop stepping the plant (the cycle and telemetry go on)."""

    cmd: Literal["pause"]


class Resume(_Req):
    """Step the plant again."""

    cmd: Literal["resume"]


class Reset(_Req):
    """Reset the plant to rest, or rolling in a gear."""

    cmd: Literal["reset"]
    gear: str | None = None
    output_speed_rad_s: float = 0.0


class SetParam(_Req):
    """Set one plant input (names in the README)."""

    cmd: Literal["set_param"]
    name: str
    value: float | bool | str


class InjectFault(_Req):
    """Make the unit under test defective (``bench_server.plant.defects``); ``none`` heals it."""

    cmd: Literal["inject_fault"]
    fault: str
    element: str | None = None
    value: float | None = None


class CommFault(_Req):
    """Start a communication fault (a ``[[fault]]`` table of a fault schedule, as JSON)."""

    cmd: Literal["comm_fault"]
    fault: dict[str, Any]


class CommClear(_Req):
    """End a communication fault by name (``*``: every one)."""

    cmd: Literal["comm_clear"]
    name: str = "*"


class Stop(_Req):
    """Stop the server cleanly."""

    cmd: Literal["stop"]


_Model = Annotated[
    Status | Pause | Resume | Reset | SetParam | InjectFault | CommFault | CommClear | Stop,
    Field(discriminator="cmd"),
]
_ADAPTER: TypeAdapter[_Model] = TypeAdapter(_Model)


def parse_request(raw: bytes) -> Request:
    """Validate one request.

    :raises ValueError: with a human-readable reason.
    """
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BenchValueError(f"not a JSON request: {err}") from err
    try:
        model = _ADAPTER.validate_python(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "request"
        raise BenchValueError(f"{where}: {first['msg']}") from err
    if isinstance(model, CommFault):
        try:
            spec = FaultConfig.model_validate(model.fault)
        except ValidationError as err:
            raise BenchValueError(fault_error("request", err, "fault").line()) from err
        return station_requests.CommFault(fault=spec)
    kind = getattr(station_requests, type(model).__name__)
    req: Request = kind(**model.model_dump())
    return req
