"""The tag map at S7 addresses: parsing, the default layout, encoding and write checks."""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench_server.config.plc import load_tag_map
from bench_server.core.errors import ConfigError
from bench_server.core.image import DType, Table, Tag
from bench_server.core.s7map import S7Address, S7Map, default_layout, parse_address

if TYPE_CHECKING:
    from pathlib import Path


def tag(name: str, dtype: str, writable: bool = False, s7: str | None = None, **kw: float) -> Tag:
    table = {
        (True, True): Table.COIL, (True, False): Table.DISCRETE_INPUT,
        (False, True): Table.HOLDING, (False, False): Table.INPUT,
    }[(dtype == "bool", writable)]  # fmt: skip
    address = sum(map(ord, name)) % 1000 * 2  # distinct enough for these maps
    return Tag(name, table, address, DType(dtype), writable=writable, s7=s7, **kw)  # type: ignore[arg-type]


def test_addresses_parse_in_siemens_notation_and_refuse_what_does_not_fit() -> None:
    assert parse_address("DB1.DBX0.3", DType.BOOL) == S7Address(1, 0, 3, 0)
    assert parse_address("db2.dbw10", DType.INT16) == S7Address(2, 10, 0, 2)
    assert parse_address("DB7.DBD4", DType.FLOAT32) == S7Address(7, 4, 0, 4)
    assert str(S7Address(1, 0, 3, 0)) == "DB1.DBX0.3"
    bad = {
        ("M0.1", DType.BOOL): "is not DB<n>.DBX<byte>.<bit>",
        ("DB1.DBW0", DType.FLOAT32): "a REAL needs DBD",
        ("DB1.DBX0", DType.BOOL): "a BOOL needs a bit 0..7",
        ("DB1.DBX0.8", DType.BOOL): "a BOOL needs a bit 0..7",
        ("DB0.DBW0", DType.UINT16): "DB 1..65535",
        ("DB1.DBW3", DType.INT16): "start at even bytes",
    }
    for (text, dtype), why in bad.items():
        with pytest.raises(ValueError, match=why):
            parse_address(text, dtype)


def test_the_default_layout_packs_bools_and_aligns_words_per_block() -> None:
    tags = [
        tag("a", "bool", True), tag("b", "bool", True), tag("sp", "float32", True),
        tag("c", "bool", True), tag("w", "float32"), tag("t", "int16"),
        tag("x", "float32"), tag("st", "uint16"), tag("ok", "bool"), tag("n", "uint16"),
    ]  # fmt: skip
    lay = {n: str(a) for n, a in default_layout(tags).items()}
    assert lay == {
        "a": "DB1.DBX0.0", "b": "DB1.DBX0.1", "sp": "DB1.DBD2", "c": "DB1.DBX6.0",
        "w": "DB2.DBD0", "t": "DB2.DBW4", "x": "DB2.DBD6",
        "st": "DB3.DBW0", "ok": "DB3.DBX2.0", "n": "DB3.DBW4",
    }  # fmt: skip
    m = S7Map(tags)
    assert m.sizes == {1: 8, 2: 10, 3: 6}  # each rounded up to an even length
    assert m.writable == {1: True, 2: False, 3: False}


def test_the_shipped_map_states_the_default_layout_explicitly() -> None:
    tags = load_tag_map()
    assert all(t.s7 is not None for t in tags)
    bare = [Tag(t.name, t.table, t.address, t.dtype, t.scale, t.word_order, t.writable,
                t.minimum, t.maximum) for t in tags]  # fmt: skip
    assert S7Map(tags).at == S7Map(bare).at == default_layout(tags)


def test_values_encode_big_endian_scaled_and_saturated() -> None:
    tags = [
        tag("on", "bool", s7="DB5.DBX0.2"), tag("oil", "int16", s7="DB5.DBW2", scale=0.1),
        tag("cnt", "uint16", s7="DB5.DBW4"), tag("p", "float32", s7="DB5.DBD6"),
        tag("big", "int32", s7="DB5.DBD10"), tag("huge", "float32", s7="DB5.DBD14"),
    ]  # fmt: skip
    m = S7Map(tags)
    v = {"on": 1.0, "oil": 80.27, "cnt": 70000.0, "p": -2.5, "big": math.nan, "huge": 1e40}
    assert m.encode(v)[5] == (b"\x04\x00" + struct.pack(">hHfif", 803, 65535, -2.5, 0, math.inf))


def test_writes_are_checked_against_the_map_before_anything_is_taken() -> None:
    tags = [
        tag("go", "bool", True, s7="DB1.DBX0.0"), tag("stop", "bool", True, s7="DB1.DBX0.1"),
        tag("sp", "float32", True, s7="DB1.DBD2", minimum=0.0, maximum=600.0),
        tag("w", "float32", s7="DB2.DBD0"),
    ]  # fmt: skip
    m = S7Map(tags)
    now = bytes(6)
    assert m.check_write(1, 2, struct.pack(">f", 150.0), now) == [("sp", 150.0)]
    # a byte of command bits: only the bits that change are taken
    assert m.check_write(1, 0, b"\x02", b"\x01" + bytes(5)) == [("go", 0.0), ("stop", 1.0)]
    assert m.check_write(1, 0, b"\x03", b"\x01" + bytes(5)) == [("stop", 1.0)]
    assert m.check_write(1, 0, b"\x01", now, bit=1) == [("stop", 1.0)]  # a BIT item
    assert m.check_write(1, 0, b"\x06", now) == 0x03  # bit 2: no tag
    assert m.check_write(1, 0, b"\x01", now, bit=5) == 0x03
    assert m.check_write(1, 2, struct.pack(">f", 601.0), now) == 0x03  # out of range
    assert m.check_write(1, 0, b"\x01\x00" + struct.pack(">f", -1.0), now) == 0x03
    assert m.check_write(1, 4, b"\x00\x00", now) == 0x07  # the middle of DBD2
    assert m.check_write(1, 2, b"\x00\x00", now) == 0x07  # half of it
    assert m.check_write(1, 4, struct.pack(">f", 1.0), now) == 0x05  # past the end (6 bytes)
    assert m.check_write(2, 0, struct.pack(">f", 1.0), bytes(4)) == 0x03  # read-only block
    assert m.check_write(3, 0, b"\x00", bytes(1)) == 0x0A


def test_a_block_of_commands_and_values_both_or_overlapping_tags_are_refused() -> None:
    with pytest.raises(ValueError, match=r"DB1 holds writable and read-only tags \(w\)"):
        S7Map([tag("go", "bool", True, s7="DB1.DBX0.0"), tag("w", "float32", s7="DB1.DBD2")])
    with pytest.raises(ValueError, match=r"tags a and b overlap at DB2\.DBW2$"):
        S7Map([tag("a", "float32", s7="DB2.DBD0"), tag("b", "uint16", s7="DB2.DBW2")])
    with pytest.raises(ValueError, match=r"tags a and b overlap at DB2\.DBX0\.1$"):
        S7Map([tag("a", "uint16", s7="DB2.DBW0"), tag("b", "bool", s7="DB2.DBX0.1")])
    with pytest.raises(ValueError, match=r"tags a and b overlap at DB2\.DBW0$"):
        S7Map([tag("a", "bool", s7="DB2.DBX1.7"), tag("b", "uint16", s7="DB2.DBW0")])


def test_the_tag_map_file_names_the_field_of_a_bad_address(tmp_path: Path) -> None:
    f = tmp_path / "map.toml"
    f.write_text('[tags.sp]\ntable = "holding"\naddress = 0\ntype = "float32"\nwritable = true\n'
                 's7 = "DB1.DBW0"\n')  # fmt: skip
    with pytest.raises(ConfigError) as info:
        load_tag_map(f)
    assert (info.value.source, info.value.field) == (str(f), "tags.sp.s7")
    assert info.value.reason == "s7 address 'DB1.DBW0': a REAL needs DBD"
    f.write_text('[tags.sp]\ntable = "holding"\naddress = 0\ntype = "float32"\nwritable = true\n'
                 's7 = "DB1.DBD0"\n[tags.w]\ntable = "input"\naddress = 0\ntype = "uint16"\n'
                 's7 = "DB1.DBW4"\n')  # fmt: skip
    with pytest.raises(ConfigError) as info:
        load_tag_map(f)
    assert info.value.field == "tags"
    assert "DB1 holds writable and read-only tags (w)" in info.value.reason


@given(
    st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**40), 2**40).map(float)
        ),
        min_size=31,
        max_size=31,
    )
)
def test_the_compiled_encoder_gives_the_bytes_of_the_tag_by_tag_one(xs: list[float]) -> None:
    tags = load_tag_map()
    m = S7Map(tags)
    values = {t.name: x for t, x in zip(tags, xs, strict=True)}
    assert m.encode(values) == {db: m._saturated(db, values) for db in m.sizes}
