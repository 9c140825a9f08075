"""The precompiled transmit packers: bit for bit what cantools encodes, fallback where not."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench_server.config.server import _default_rx, _default_tx
from bench_server.io.can_matrix import CanMatrix
from bench_server.io.can_pack import CantoolsPacker, CompiledPacker, compile_packer

ROOT = Path(__file__).resolve().parents[2]
ALL_DBCS = sorted(
    p
    for base in ("bench_server", "configs", "tests")
    for p in (ROOT / base).rglob("*.dbc")
    if "BO_ " in p.read_text(encoding="utf-8")
)
DBCS = list({p.read_bytes(): p for p in reversed(ALL_DBCS)}.values())  # identical copies once
LAYOUTS = ROOT / "tests" / "data" / "pack_layouts.dbc"
COUNTERS = ("Alive", "Cnt")  # the alive-counter signals of the repository's DBC files


@cache
def _db(path: Path) -> Any:
    return cantools.database.load_file(str(path), strict=True)


def _messages() -> list[tuple[Path, str]]:
    return [(p, m.name) for p in DBCS for m in _db(p).messages if not m.is_multiplexed()]


@cache
def _packers(path: Path, name: str, every: int) -> tuple[Any, CompiledPacker, CantoolsPacker]:
    """Both packers of message ``name``, every ``every``-th non-counter signal mapped."""
    msg = _db(path).get_message_by_name(name)
    counter = next((s.name for s in msg.signals if s.name in COUNTERS), None)
    free = [s for s in msg.signals if s.name != counter]
    signals = [(f"{name}.{s.name}", s) for s in free[::every]]
    return msg, CompiledPacker(msg, signals, counter), CantoolsPacker(msg, signals, counter)


def _outcome(packer: Any, values: dict[str, float], counter: int) -> bytes | str:
    try:
        return bytes(packer.pack(values.__getitem__, counter))
    except (OverflowError, ValueError) as err:  # both must fail, and in the same way
        return type(err).__name__


def _value(sig: Any) -> st.SearchStrategy[float]:
    """Values across the signal's range, beyond it, its boundaries, and odd ones."""
    lo = -1000.0 if sig.minimum is None else float(sig.minimum)
    hi = 1000.0 if sig.maximum is None else float(sig.maximum)
    span = max(hi - lo, 1.0)
    step = abs(sig.scale)
    edges = [lo, hi, 0.0, -0.0, lo - step, hi + step, lo + step / 2, hi - step / 2, step / 2]
    return st.one_of(
        st.floats(lo, hi),
        st.floats(lo - span, hi + span),
        st.sampled_from(edges),
        st.integers(-(2**20), 2**20).map(float) | st.integers(-(2**20), 2**20),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(lo, hi).map(lambda v: round(v / step) * step),  # on the raw grid
        st.floats(lo, hi).map(lambda v: (math.floor(v / step) + 0.5) * step),  # on a tie
    )


@pytest.mark.parametrize("every", [1, 2])
@pytest.mark.parametrize(("path", "name"), _messages(), ids=lambda x: getattr(x, "name", x))
@settings(max_examples=250, deadline=None)
@given(data=st.data())
def test_compiled_equals_cantools(path: Path, name: str, every: int, data: st.DataObject) -> None:
    msg, fast, slow = _packers(path, name, every)
    values = {tcu: data.draw(_value(sig), label=tcu) for tcu, sig in slow.signals}
    counter = data.draw(st.integers(0, 15), label="counter")
    assert _outcome(fast, values, counter) == _outcome(slow, values, counter), msg.name


@pytest.mark.parametrize(("path", "name"), _messages(), ids=lambda x: getattr(x, "name", x))
def test_every_plain_message_compiles(path: Path, name: str) -> None:
    msg, _fast, slow = _packers(path, name, 1)
    assert compile_packer(msg, slow.signals, slow.counter_signal).compiled


def test_the_repository_dbc_files_are_all_checked() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in ALL_DBCS}
    assert {"configs/tcu_eol.dbc", "tests/data/alt_tcu.dbc", "tests/data/pack_layouts.dbc"} <= names
    assert "bench_server/config/data/tcu_eol.dbc" in names
    assert {p.read_bytes() for p in ALL_DBCS} == {p.read_bytes() for p in DBCS}


def test_a_multiplexed_message_falls_back_to_cantools() -> None:
    msg = _db(LAYOUTS).get_message_by_name("Muxed")
    signals = [("sel", msg.get_signal_by_name("Sel")), ("a", msg.get_signal_by_name("A"))]
    with pytest.raises(ValueError, match="multiplexed"):
        CompiledPacker(msg, signals, "Alive")
    packer = compile_packer(msg, signals, "Alive")
    assert isinstance(packer, CantoolsPacker)
    assert not packer.compiled
    values = {"sel": 0.0, "a": 1234.0}
    assert packer.pack(values.__getitem__, 5) == msg.encode(
        {"Sel": 0, "A": 1234, "Alive": 5}, strict=False
    )


def test_the_matrix_chooses_per_message_at_start_up() -> None:
    tx = {"t": "Mixed_Intel.Torque", "st": "Mixed_Intel.Steps", "s": "Mixed_Motorola.Speed"}
    tx |= {"m": "Muxed.A", "x": "Muxed.Sel"}
    m = CanMatrix(LAYOUTS, {}, tx, counter_signal="Alive", use_checksum=False)
    assert {k: p.compiled for k, p in m.packers.items()} == {
        "Mixed_Intel": True,
        "Mixed_Motorola": True,
        "Muxed": False,
    }
    values = {"t": 3.3, "st": 20.0, "s": -7.0, "m": 99.0, "x": 0.0}
    frames = dict(m.due(0.0, values.__getitem__))
    mux = m.db.get_message_by_name("Muxed")
    assert frames[mux.frame_id] == mux.encode({"Sel": 0, "A": 99, "Alive": 0}, strict=False)


def test_an_unmapped_signal_that_cannot_send_0_falls_back() -> None:
    msg = _db(LAYOUTS).get_message_by_name("Mixed_Intel")
    signals = [("t", msg.get_signal_by_name("Torque"))]  # Steps unmapped: 0 is raw -2
    packer = compile_packer(msg, signals, "Alive")
    assert not packer.compiled
    with pytest.raises(OverflowError):  # as today: cantools cannot encode it either
        packer.pack({"t": 1.0}.__getitem__, 0)


def test_a_layout_cantools_disagrees_on_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    msg, fast, slow = _packers(LAYOUTS, "Mixed_Intel", 1)
    monkeypatch.setattr(CompiledPacker, "pack", lambda _self, _value, _counter: bytes(8))
    assert not compile_packer(msg, slow.signals, slow.counter_signal).compiled
    assert fast.compiled


def test_due_of_the_default_matrix_equals_the_cantools_path() -> None:
    dbc = ROOT / "configs" / "tcu_eol.dbc"
    new, old = (CanMatrix(dbc, _default_rx(), _default_tx()) for _ in range(2))
    old.use_cantools()
    assert all(p.compiled for p in new.packers.values())
    assert not any(p.compiled for p in old.packers.values())
    for k in range(400):  # every frame of 4 s, counters wrap, E2E protected
        vals = {n: ((k * 31 + i * 7) % 90 - 30) * 0.377 for i, n in enumerate(new.tx_map)}
        assert new.due(k * 0.01, vals.__getitem__) == old.due(k * 0.01, vals.__getitem__)
    assert new.counters.tx == old.counters.tx > 400
