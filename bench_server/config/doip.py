"""Pydantic model of the ``[doip]`` section: the TCU's UDS diagnostics over DoIP (ISO 13400-2).

The VIN the entity announces is ``[tcu] vin``; the UDS server behind it is the one CAN uses
(docs/protocols.md, "DoIP").
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator

from bench_server.core.errors import BenchValueError

#: ISO 13400-2:2012 table 13: external test equipment
TESTER_RANGE = (0x0E00, 0x0FFF)
_Address = Annotated[int, Field(ge=0, le=0xFFFF)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _hex6(v: str) -> str:
    try:
        raw = bytes.fromhex(v)
    except ValueError:
        raw = b""
    if len(raw) != 6:
        raise BenchValueError(f"needs 6 bytes as 12 hex digits (e.g. 0200000007E1), got {v!r}")
    return raw.hex().upper()


class DoipConfig(_Model):
    """The DoIP entity of the TCU: TCP for diagnostics, UDP for vehicle identification."""

    enabled: bool = Field(True, description="serve UDS over DoIP")
    host: str = Field("127.0.0.1", description="bind address of TCP and UDP (loopback)")
    tcp_port: int = Field(13400, ge=0, le=65535, description="TCP_DATA port; 0 = any free port")
    udp_port: int = Field(
        13400, ge=0, le=65535, description="UDP_DISCOVERY port (unicast replies only); 0 = free"
    )
    protocol_version: Literal[2, 3] = Field(2, description="2 = ISO 13400-2:2012, 3 = :2019")
    logical_address: int = Field(
        0x07E1, ge=0x0001, le=0x0DFF, description="the TCU's logical address (physical)"
    )
    functional_address: int = Field(
        0xE400, ge=0xE400, le=0xEFFF, description="functional address the TCU also answers"
    )
    tester_addresses: Annotated[tuple[_Address, _Address], Strict(False)] = Field(
        TESTER_RANGE, description="first and last source address a tester may activate"
    )
    activation_types: Annotated[tuple[Annotated[int, Field(ge=0, le=0xFF)], ...], Strict(False)] = (
        Field((0x00, 0x01), min_length=1, description="routing activation types accepted")
    )
    authentication: int | None = Field(
        None,
        ge=0,
        le=0xFFFF_FFFF,
        description="OEM-specific value a routing activation must carry; null = none needed",
    )
    eid: str = Field("0200000007E1", description="entity identification (6 bytes, hex)")
    gid: str = Field("0200000007E1", description="group identification (6 bytes, hex)")
    max_testers: int = Field(4, ge=1, le=255, description="sockets that may be activated at once")
    max_payload_bytes: int = Field(
        4099, ge=12, le=1 << 24, description="largest DoIP payload taken (4 + 4095 UDS bytes)"
    )
    buffer_bytes: int = Field(
        65536, ge=12, le=1 << 26, description="request bytes waiting for the cycle, all testers"
    )
    initial_inactivity_s: float = Field(
        2.0, gt=0.0, le=3600.0, description="connected, no routing activation: closed"
    )
    general_inactivity_s: float = Field(
        300.0, gt=0.0, le=86400.0, description="activated, nothing sent or received: closed"
    )
    alive_check_s: float = Field(
        0.5, gt=0.0, le=60.0, description="wait for an alive check response"
    )

    @field_validator("eid", "gid")
    @classmethod
    def _six_bytes(cls, v: str) -> str:
        return _hex6(v)

    @field_validator("tester_addresses")
    @classmethod
    def _testers(cls, v: tuple[int, int]) -> tuple[int, int]:
        lo, hi = v
        if not TESTER_RANGE[0] <= lo <= hi <= TESTER_RANGE[1]:
            raise BenchValueError(
                f"needs [first, last] within 0x0E00..0x0FFF (external test equipment), got "
                f"[0x{lo:04X}, 0x{hi:04X}]"
            )
        return v
