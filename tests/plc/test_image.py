"""Register encoding of the tags: hypothesis round trips over types, scales and word orders."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench_server.core.image import DType, ProcessImage, Table, Tag, check_map

scales = st.sampled_from([1.0, 0.1, 0.01, 0.5, 10.0])
orders = st.sampled_from(["big", "little"])


@given(value=st.integers(-(2**15), 2**15 - 1), scale=scales)
def test_int16_round_trip(value: int, scale: float) -> None:
    t = Tag("x", Table.HOLDING, 0, DType.INT16, scale=scale)
    words = t.encode(value * scale)
    assert len(words) == 1
    assert 0 <= words[0] <= 0xFFFF
    assert t.decode(words) == pytest.approx(value * scale)


@given(value=st.integers(0, 2**16 - 1), scale=scales)
def test_uint16_round_trip(value: int, scale: float) -> None:
    t = Tag("x", Table.INPUT, 0, DType.UINT16, scale=scale)
    assert t.decode(t.encode(value * scale)) == pytest.approx(value * scale)


@given(value=st.integers(-(2**31), 2**31 - 1), scale=scales, order=orders)
def test_int32_round_trip(value: int, scale: float, order: str) -> None:
    t = Tag("x", Table.HOLDING, 10, DType.INT32, scale=scale, word_order=order)
    words = t.encode(value * scale)
    assert len(words) == 2
    assert t.decode(words) == pytest.approx(value * scale, rel=1e-12, abs=scale)


@given(value=st.floats(-1e6, 1e6, width=32, allow_subnormal=False), scale=scales, order=orders)
def test_float32_round_trip(value: float, scale: float, order: str) -> None:
    t = Tag("x", Table.INPUT, 4, DType.FLOAT32, scale=scale, word_order=order)
    got = t.decode(t.encode(value))
    assert got == pytest.approx(value, rel=1e-6, abs=1e-30)


def test_float32_word_orders_are_mirror_images() -> None:
    big = Tag("x", Table.HOLDING, 0, DType.FLOAT32, word_order="big")
    little = Tag("x", Table.HOLDING, 0, DType.FLOAT32, word_order="little")
    assert big.encode(123.5) == struct.unpack(">HH", struct.pack(">f", 123.5))
    assert little.encode(123.5) == tuple(reversed(big.encode(123.5)))


def test_out_of_type_values_are_refused() -> None:
    with pytest.raises(ValueError, match="does not fit"):
        Tag("x", Table.HOLDING, 0, DType.INT16).encode(40000)
    with pytest.raises(ValueError, match="does not fit"):
        Tag("x", Table.HOLDING, 0, DType.UINT16, scale=0.1).encode(-1.0)


def test_range_check() -> None:
    t = Tag("sp", Table.HOLDING, 0, DType.FLOAT32, writable=True, minimum=0.0, maximum=600.0)
    assert t.in_range(100.0)
    assert not t.in_range(601.0)
    assert not t.in_range(math.nan)
    b = Tag("on", Table.COIL, 0, DType.BOOL, writable=True)
    assert b.in_range(1)
    assert not b.in_range(2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"table": Table.HOLDING, "dtype": DType.BOOL}, "does not fit"),
        ({"table": Table.COIL, "dtype": DType.INT16}, "does not fit"),
        ({"table": Table.INPUT, "dtype": DType.INT16, "writable": True}, "read-only"),
        ({"table": Table.HOLDING, "dtype": DType.INT32, "address": 65535}, "address"),
        ({"table": Table.HOLDING, "dtype": DType.INT16, "scale": 0.0}, "scale"),
        ({"table": Table.HOLDING, "dtype": DType.INT32, "word_order": "middle"}, "word_order"),
    ],
)
def test_bad_tags_are_refused(kwargs: dict, match: str) -> None:
    args = {"name": "x", "address": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        Tag(**args)


def test_overlaps_and_duplicates_are_refused() -> None:
    a = Tag("a", Table.HOLDING, 0, DType.FLOAT32)
    with pytest.raises(ValueError, match="overlap"):
        check_map([a, Tag("b", Table.HOLDING, 1, DType.INT16)])
    with pytest.raises(ValueError, match="twice"):
        check_map([a, Tag("a", Table.INPUT, 0, DType.INT16)])
    check_map([a, Tag("b", Table.INPUT, 1, DType.INT16)])  # other table: fine


def test_process_image_reads_publishes_and_validates_writes() -> None:
    from bench_server.core.image import ProcessImage

    img = ProcessImage(
        [
            Tag("w_out", Table.INPUT, 0, DType.FLOAT32),
            Tag("status", Table.INPUT, 2, DType.UINT16),
            Tag(
                "speed_sp",
                Table.HOLDING,
                0,
                DType.FLOAT32,
                writable=True,
                minimum=0.0,
                maximum=600.0,
            ),
            Tag("mode_ro", Table.HOLDING, 2, DType.UINT16),
            Tag("drives", Table.COIL, 0, DType.BOOL, writable=True),
        ]
    )
    img.publish("w_out", 100.25)
    img.publish("status", 70000)  # clamped into uint16
    assert img.value("w_out") == pytest.approx(100.25)
    assert img.value("status") == 65535
    assert img.read(Table.INPUT, 0, 3) == [
        *Tag("x", Table.INPUT, 0, DType.FLOAT32).encode(100.25),
        65535,
    ]
    assert img.read(Table.INPUT, 2, 2) == 0x02  # register 3 is not mapped
    sp = Tag("x", Table.HOLDING, 0, DType.FLOAT32).encode(250.0)
    assert img.check_write(Table.HOLDING, 0, list(sp)) == [("speed_sp", 250.0)]
    assert (
        img.check_write(
            Table.HOLDING, 0, list(Tag("x", Table.HOLDING, 0, DType.FLOAT32).encode(700.0))
        )
        == 0x03
    )
    assert img.check_write(Table.HOLDING, 1, [0]) == 0x02  # splits the float
    assert img.check_write(Table.HOLDING, 2, [1]) == 0x02  # read-only tag
    assert img.check_write(Table.HOLDING, 0, [*sp, 1]) == 0x02  # runs into the read-only tag
    assert img.check_write(Table.COIL, 0, [1]) == [("drives", 1.0)]
    assert img.value("speed_sp") == 0.0  # validation alone does not change the image


def test_lazy_publishing_asks_the_provider_once_per_cycle() -> None:
    img = ProcessImage(
        [Tag("w", Table.INPUT, 0, DType.FLOAT32), Tag("n", Table.INPUT, 2, DType.UINT16)]
    )
    state = {"w": 1.5, "n": 7.0}
    calls = []

    def provider() -> list[float]:
        calls.append(1)
        return list(state.values())

    img.bind(list(state), provider)
    assert img.value("w") == 1.5
    assert img.read(Table.INPUT, 2, 1) == [7]
    assert len(calls) == 1  # two reads, one encoding
    state["w"] = 2.5
    assert img.value("w") == 1.5  # not invalidated yet: still the last cycle's value
    img.invalidate()
    assert len(calls) == 1  # invalidating costs nothing by itself
    assert img.value("w") == 2.5
    assert len(calls) == 2


@given(
    st.lists(
        st.tuples(
            st.sampled_from(list(DType)),
            st.sampled_from(["big", "little"]),
            st.sampled_from([1.0, 0.1, 2.0]),
            st.one_of(
                st.floats(allow_nan=True, allow_infinity=True, width=64),
                st.integers(-(2**40), 2**40).map(float),
            ),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_batched_refresh_equals_publishing_tag_by_tag(spec: list) -> None:
    """The one-struct refresh gives the same words as publish(), saturation and NaN included."""
    tags, vals, a_reg, a_bit = [], [], 0, 0
    for i, (dt, order, scale, v) in enumerate(spec):
        if dt == DType.BOOL:
            tags.append(Tag(f"t{i}", Table.COIL, a_bit, dt))
            a_bit += 1
        else:
            tags.append(Tag(f"t{i}", Table.INPUT, a_reg, dt, scale, order))
            a_reg += tags[-1].width
        vals.append(v)
    lazy, eager = ProcessImage(tags), ProcessImage(tags)
    lazy.bind([t.name for t in tags], lambda: vals)
    for t, v in zip(tags, vals, strict=True):
        eager.publish(t.name, v)
    for table in (Table.COIL, Table.INPUT):
        n = a_bit if table == Table.COIL else a_reg
        assert lazy.read(table, 0, n) == eager.read(table, 0, n)
