"""CAN and UDS impairments on frames, sans I/O, with the bench's own DBC protection."""

from __future__ import annotations

import pytest

from bench_server.config import load_config
from bench_server.config.faults import FaultConfig
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix
from bench_server.faults.can import CanImpairer, Protection, UdsImpairer
from bench_server.faults.layer import FaultLayer

SPEEDS, STATUS = 0x181, 0x184  # TCU_Speeds (10 ms) and TCU_Status, both E2E-protected
MS = 1_000_000


@pytest.fixture
def matrix():  # type: ignore[no-untyped-def]
    cfg = load_config(None)
    return build_matrix(cfg, load_bench_params(cfg), None)


def frames(matrix, n: int) -> list[tuple[int, bytes]]:  # type: ignore[no-untyped-def]
    """n TCU_Speeds frames as the bench encodes them (counter 0, 1, 2, ...)."""
    cfg = load_config(None)
    fresh = build_matrix(cfg, load_bench_params(cfg), None)  # its own transmit schedule
    out = []
    for k in range(n):
        out += [(f, d) for f, d in fresh.due(k * 0.010, lambda _n: 0.0) if f == SPEEDS]
    return out


def impairer(matrix, *faults: dict[str, object], seed: int = 0) -> CanImpairer:  # type: ignore[no-untyped-def]
    specs = [FaultConfig.model_validate({"endpoint": "can", **f}) for f in faults]
    layer = FaultLayer(specs, seed)
    layer.update(0.0, lambda _n: 0.0)
    prot = {fid: Protection(e2e, bits) for fid, (e2e, bits) in matrix.protection().items()}
    return CanImpairer(layer, prot, MS // 2)


def run(imp: CanImpairer, sent: list[tuple[int, bytes]], direction: str = "to_client") -> list:
    """Pass frames, one per 10 ms cycle, releasing as the endpoint does; return what went out."""
    out = []
    for k, (fid, data) in enumerate([*sent, *[(None, None)] * 10]):
        imp.stamp_ns = k * 10 * MS
        out += [(k, f, d) for f, d, _ in imp.release(direction, imp.stamp_ns + MS // 2)]
        if fid is not None:
            out += [(k, f, d) for f, d, _ in imp.frame(direction, fid, data)]
    return out


def counter(data: bytes) -> int:
    return data[6] >> 4  # TCU_Speeds.Alive: bits 52..55


def test_drop_with_probability_one_drops_every_frame_of_its_id_only(matrix) -> None:  # type: ignore[no-untyped-def]
    imp = impairer(matrix, {"kind": "drop", "frame_ids": [SPEEDS]})
    sent = [*frames(matrix, 5), (STATUS, bytes(8))]
    assert run(imp, sent) == [(5, STATUS, bytes(8))]
    assert imp.counters["dropped"] == 5


def test_drop_draws_are_the_seeds(matrix) -> None:  # type: ignore[no-untyped-def]
    def kept(seed: int) -> list[int]:
        imp = impairer(matrix, {"kind": "drop", "probability": 0.3}, seed=seed)
        return [counter(d) for _, _, d in run(imp, frames(matrix, 64))]

    assert kept(1) == kept(1)
    assert kept(1) != kept(2)
    assert 30 < len(kept(1)) < 60


def test_a_delay_is_a_whole_number_of_cycles_and_keeps_the_order(matrix) -> None:  # type: ignore[no-untyped-def]
    imp = impairer(matrix, {"kind": "delay", "delay_ms": 30.0})
    out = run(imp, frames(matrix, 4))
    assert [(k, counter(d)) for k, _, d in out] == [(3, 0), (4, 1), (5, 2), (6, 3)]


def test_duplicate_sends_a_frame_twice(matrix) -> None:  # type: ignore[no-untyped-def]
    imp = impairer(matrix, {"kind": "duplicate"})
    out = run(imp, frames(matrix, 2))
    assert [counter(d) for _, _, d in out] == [0, 0, 1, 1]


def test_corrupt_crc_breaks_only_the_checksum(matrix) -> None:  # type: ignore[no-untyped-def]
    e2e = matrix.e2e(matrix.db.get_message_by_frame_id(SPEEDS))
    imp = impairer(matrix, {"kind": "corrupt_crc"})
    sent = frames(matrix, 3)
    out = run(imp, sent)
    for (_, good), (_, _, bad) in zip(sent, out, strict=True):
        assert e2e.verify(good, SPEEDS)
        assert not e2e.verify(bad, SPEEDS)
        assert counter(bad) == counter(good)
        assert bytes(b ^ g for b, g in zip(bad, good, strict=True)).count(0) == 7  # one byte


def test_freeze_and_skip_counter_keep_a_valid_checksum(matrix) -> None:  # type: ignore[no-untyped-def]
    e2e = matrix.e2e(matrix.db.get_message_by_frame_id(SPEEDS))
    frozen = run(impairer(matrix, {"kind": "freeze_counter"}), frames(matrix, 4))
    assert [counter(d) for _, _, d in frozen] == [0, 0, 0, 0]
    skipped = run(impairer(matrix, {"kind": "skip_counter"}), frames(matrix, 4))
    assert [counter(d) for _, _, d in skipped] == [1, 3, 5, 7]  # one more step at each frame
    assert all(e2e.verify(d, SPEEDS) for _, _, d in frozen + skipped)


def test_wrong_dlc_cuts_the_frame(matrix) -> None:  # type: ignore[no-untyped-def]
    out = run(impairer(matrix, {"kind": "wrong_dlc", "dlc": 3}), frames(matrix, 2))
    assert [len(d) for _, _, d in out] == [3, 3]


def test_bus_off_drops_both_ways_and_babble_sends_its_load(matrix) -> None:  # type: ignore[no-untyped-def]
    imp = impairer(matrix, {"kind": "bus_off"})
    assert run(imp, frames(matrix, 3)) == []
    assert run(imp, frames(matrix, 3), "to_bench") == []
    bab = impairer(matrix, {"kind": "babble", "load": 0.25, "bitrate": 500_000})
    n = sum(len(bab.babble(0.001)) for _ in range(1000))
    assert n == 1000  # 0.25 * 500 kbit/s / 125 bit per frame = 1000 frames/s
    assert bab.counters["babbled"] == 1000


def test_to_bench_faults_leave_the_bench_s_own_frames_alone(matrix) -> None:  # type: ignore[no-untyped-def]
    imp = impairer(matrix, {"kind": "drop", "direction": "to_bench"})
    assert len(run(imp, frames(matrix, 3))) == 3
    assert run(imp, frames(matrix, 3), "to_bench") == []


def test_uds_delay_and_loss_act_on_whole_payloads() -> None:
    specs = [FaultConfig.model_validate({"endpoint": "uds", "kind": "delay", "delay_ms": 20.0}),
             FaultConfig.model_validate({"endpoint": "uds", "kind": "loss",
                                         "direction": "to_bench"})]  # fmt: skip
    layer = FaultLayer(specs)
    layer.update(0.0, lambda _n: 0.0)
    u = UdsImpairer(layer, MS // 2)
    assert u.payload("to_bench", b"\x3e\x00", 0) == []  # lost
    assert u.payload("to_client", b"\x7e\x00", 0) == []  # held
    assert u.release("to_client", 19 * MS + MS // 2) == []
    assert u.release("to_client", 20 * MS + MS // 2) == [b"\x7e\x00"]
    assert u.counters == {"lost": 1, "delayed": 1}
