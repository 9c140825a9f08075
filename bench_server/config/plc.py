"""The PLC's tag map: ``configs/plc_modbus.toml`` -> :class:`~bench_server.core.image.Tag` list.

Each ``[tags.<name>]`` entry gives the Modbus table, the 0-based address, the type, a scale,
the word order of 32-bit types, whether the automation may write it, and its range.  The tag
names the PLC understands are its inputs (commands) and its actual values; see the shipped
file.  Overlapping addresses, a type in the wrong table or a writable input register are
refused with the tag named.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from bench_server.config.loader import read_toml, validation_error
from bench_server.core.errors import ConfigError
from bench_server.core.image import DType, Table, Tag, check_map
from bench_server.core.s7map import S7Map, parse_address

#: the built-in map (a copy of configs/plc_modbus.toml, kept equal by a test)
DEFAULT_TAG_MAP = Path(__file__).with_name("data") / "plc_modbus.toml"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TagConfig(_Model):
    """One tag of the process image."""

    table: Literal["coil", "discrete_input", "holding", "input"] = Field(description="Modbus table")
    address: int = Field(ge=0, le=65535, description="0-based address")
    type: Literal["bool", "int16", "uint16", "int32", "float32"] = Field(description="encoding")
    scale: float = Field(1.0, description="engineering value = raw * scale")
    word_order: Literal["big", "little"] = Field("big", description="32-bit word order")
    writable: bool = Field(False, description="the automation may write it")
    min: float | None = Field(None, description="smallest value a write may set")
    max: float | None = Field(None, description="largest value a write may set")
    description: str = Field("", description="what the tag means, with its unit")
    s7: str | None = Field(
        None, description="S7 address: DB<n>.DBX<byte>.<bit>, DB<n>.DBW<byte>, DB<n>.DBD<byte>"
    )


class TagMapConfig(_Model):
    """A tag-map file."""

    tags: dict[str, TagConfig] = Field(description="tag name -> definition")


def load_tag_map(path: str | Path | None = None) -> list[Tag]:
    """Read and check a tag map (built-in when ``path`` is None).

    :raises ConfigError: naming the file, the tag and the reason.
    """
    path = Path(path) if path is not None else DEFAULT_TAG_MAP
    try:
        cfg = TagMapConfig.model_validate(read_toml(path))
    except ValidationError as err:
        raise ConfigError(str(path), *validation_error(err)) from err
    tags = []
    for name, t in cfg.tags.items():
        try:
            tags.append(
                Tag(
                    name,
                    Table(t.table),
                    t.address,
                    DType(t.type),
                    t.scale,
                    t.word_order,
                    t.writable,
                    t.min,
                    t.max,
                    t.s7,
                )
            )
        except ValueError as err:
            raise ConfigError(
                str(path), f"tags.{name}", str(err).removeprefix(f"{name}: ")
            ) from err
    try:
        check_map(tags)
    except ValueError as err:
        raise ConfigError(str(path), "tags", str(err)) from err
    for tag in tags:
        if tag.s7 is not None:
            try:
                parse_address(tag.s7, tag.dtype)
            except ValueError as err:
                raise ConfigError(str(path), f"tags.{tag.name}.s7", str(err)) from err
    try:
        S7Map(tags)
    except ValueError as err:
        raise ConfigError(str(path), "tags", str(err)) from err
    return tags
