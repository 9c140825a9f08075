"""CAN end-to-end protection: checksum profiles over the bytes as sent, the alive-counter rule.

Expected checksums come from ``ref_crc8`` below (a bitwise CRC-8/SAE-J1850 written here) or
from crccheck, never from the implementation under test.
"""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850  # type: ignore[import-untyped]
from hypothesis import given
from hypothesis import strategies as st

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.server import _default_rx, _default_tx
from bench_server.config.station import build_matrix
from bench_server.core.errors import ConfigError
from bench_server.io.can_e2e import (
    E2ESettings,
    crc8_sae_j1850,
    field_bits,
    read_field,
    write_field,
)
from bench_server.io.can_matrix import CanMatrix, MatrixError

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "configs" / "tcu_eol.dbc"
ALT = ROOT / "tests" / "data" / "alt_tcu.dbc"

# EOL_Cmd_A (0x201): PCmd_B08 = 6.00 bar (raw 600), EolModeReq = 1, Alive = 3; every bit the
# DBC does not use (38..47, 52..55) set to 1; byte 7 is the checksum.
BODY = bytes([0x58, 0x02, 0x00, 0x00, 0xD0, 0xFF, 0xF3])


def ref_crc8(data: bytes) -> int:
    """CRC-8/SAE-J1850, bit by bit: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def sae_frame(fid: int, body7: bytes) -> bytes:
    return body7 + bytes([ref_crc8(body7 + b"\x00" + fid.to_bytes(2, "big"))])


def matrix(**e2e: E2ESettings) -> CanMatrix:
    return CanMatrix(DBC, _default_rx(), _default_tx(), e2e=e2e)


def cmd_a(counter: int, data_id: int | None = None) -> bytes:
    body = BODY[:6] + bytes([0xF0 | counter])
    if data_id is None:
        return sae_frame(0x201, body)
    return body + bytes([ref_crc8(bytes([data_id & 0xFF, data_id >> 8]) + body)])


def test_known_answers() -> None:
    assert ref_crc8(b"123456789") == 0x4B
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B  # = AUTOSAR Crc_CalculateCRC8's check
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert sae_frame(0x201, BODY) == BODY + b"\xaf"
    assert ref_crc8(b"\x23\x01" + BODY) == 0x28  # autosar_p1, data id 0x0123 low byte first


def test_unused_bits_set_and_the_crc_over_the_sent_bytes_is_accepted() -> None:
    m = matrix()
    frame = BODY + b"\xaf"
    # the old check re-encoded the decoded signals, which zeroes the unused bits: other CRC
    msg = m.db.get_message_by_name("EOL_Cmd_A")
    raw = msg.decode(frame, decode_choices=False, scaling=False)
    reencoded = bytes(msg.encode({**raw, "Checksum": 0}, scaling=False))
    assert ref_crc8(reencoded + b"\x02\x01") != 0xAF
    assert m.receive_frame(0x201, frame, 0.0)
    assert m.counters.rx_ok == 1
    assert m.counters.bad_checksum == 0


@pytest.mark.parametrize("wrong", [0xAE, 0x7E, 0x00])
def test_unused_bits_set_and_a_wrong_crc_is_bad_checksum(wrong: int) -> None:
    m = matrix()
    assert not m.receive_frame(0x201, BODY + bytes([wrong]), 0.0)
    assert m.counters.bad_checksum == 1
    assert m.counters.rx_ok == 0


def test_a_flipped_unused_bit_is_bad_checksum() -> None:
    m = matrix()
    frame = bytearray(BODY + b"\xaf")
    frame[5] ^= 0x01  # bit 40: unused by the DBC, covered by the CRC
    assert not m.receive_frame(0x201, bytes(frame), 0.0)
    assert m.counters.bad_checksum == 1


def test_autosar_p1_over_data_id_low_byte_first_and_the_payload_without_the_crc() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings("autosar_p1", 0x0123))
    assert m.receive_frame(0x201, BODY + b"\x28", 0.0)
    assert not m.receive_frame(0x201, BODY[:6] + b"\xf4" + b"\xaf", 0.01)  # the SAE CRC: wrong
    assert m.counters.bad_checksum == 1
    assert not m.receive_frame(0x201, cmd_a(4, data_id=0x2301), 0.01)  # id byte order swapped
    assert m.counters.bad_checksum == 2
    assert m.receive_frame(0x201, cmd_a(4, data_id=0x0123), 0.01)


def test_profile_none_accepts_any_checksum_byte() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings("none"))
    assert m.receive_frame(0x201, BODY + b"\x00", 0.0)
    assert m.receive_frame(0x201, BODY[:6] + b"\xf4\x99", 0.01)


def test_counter_wrap_15_to_0_is_accepted_without_a_jump() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings(max_delta_counter=1))
    for k, cnt in enumerate([14, 15, 0, 1]):
        assert m.receive_frame(0x201, cmd_a(cnt), k * 0.01)
    assert m.counters.rx_ok == 4
    assert (m.counters.counter_jumps, m.counters.lost_frames, m.counters.wrong_sequence) == (0,) * 3


def test_counter_jump_within_max_delta_is_accepted_and_counted() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings(max_delta_counter=2))
    assert m.receive_frame(0x201, cmd_a(15), 0.0)
    assert m.receive_frame(0x201, cmd_a(1), 0.01)  # 15 -> 1 across the wrap: one frame lost
    assert m.counters.counter_jumps == 1
    assert m.counters.lost_frames == 1


def test_counter_repeat_is_refused_as_stale() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings(max_delta_counter=2))
    assert m.receive_frame(0x201, cmd_a(7), 0.0)
    assert not m.receive_frame(0x201, cmd_a(7), 0.01)
    assert m.counters.stale_counter == 1
    assert m.counters.rx_ok == 1


def test_counter_jump_beyond_max_delta_is_refused_then_resynchronised() -> None:
    m = matrix(EOL_Cmd_A=E2ESettings(max_delta_counter=2))
    assert m.receive_frame(0x201, cmd_a(2), 0.0)
    assert not m.receive_frame(0x201, cmd_a(5), 0.01)  # a step of 3 > 2
    assert m.counters.wrong_sequence == 1
    assert m.counters.rx_ok == 1
    assert m.receive_frame(0x201, cmd_a(6), 0.02)  # 5 is the new reference
    assert m.counters.rx_ok == 2
    assert m.counters.lost_frames == 0


def test_default_counter_rule_is_todays_any_step_but_a_repeat() -> None:
    m = matrix()
    assert m.receive_frame(0x201, cmd_a(0), 0.0)
    assert m.receive_frame(0x201, cmd_a(15), 0.01)  # a step of 15
    assert m.counters.counter_jumps == 1
    assert m.counters.lost_frames == 14
    assert m.counters.wrong_sequence == 0


def _tx_frames(m: CanMatrix) -> dict[int, bytes]:
    values = {n: 0.0 for n in _default_tx()} | {"w_in_rpm": 1000.0, "eol_mode": 1, "session": 3}
    return dict(m.due(0.0, values.__getitem__))


def test_tx_frames_of_each_profile_verify_independently() -> None:
    m = matrix(
        TCU_Speeds=E2ESettings("autosar_p1", 0x0456),
        TCU_Pressures_A=E2ESettings("none"),
    )
    sent = _tx_frames(m)
    # TCU_Speeds: W_In = 1000 rpm (raw 2000 = 0x07D0), Alive = 0, autosar_p1 with 0x0456
    speeds = sent[0x181]
    assert speeds[:7] == bytes([0xD0, 0x07, 0, 0, 0, 0, 0])
    assert speeds[7] == ref_crc8(b"\x56\x04" + speeds[:7])
    assert sent[0x182][7] == 0  # none: the checksum stays zero
    # TCU_Status: EolMode = 1, Session = 3, crc8_sae_j1850 (default) over 8 bytes + id 0x0184
    status = sent[0x184]
    assert status[:7] == bytes([0x01, 0x03, 0, 0, 0, 0, 0])
    assert status == sae_frame(0x184, status[:7])
    assert status[7] == ref_crc8(bytes([1, 3, 0, 0, 0, 0, 0, 0, 0x01, 0x84]))
    assert sent[0x183] == sae_frame(0x183, sent[0x183][:7])


@pytest.mark.parametrize(
    ("message", "signal"),
    [
        ("GS_Status", "Crc"),
        ("GS_Status", "Cnt"),
        ("GS_Status", "Eingang"),
        ("Pruefstand_Soll", "Soll_B05"),
    ],
)
def test_field_bits_follow_the_dbc_layout_in_motorola_order(message: str, signal: str) -> None:
    db = cantools.database.load_file(str(ALT))
    msg = db.get_message_by_name(message)
    sig = next(s for s in msg.signals if s.name == signal)
    ones = (1 << sig.length) - 1
    mask = bytes(msg.encode({s.name: 0 for s in msg.signals} | {signal: ones}, scaling=False))
    bits = field_bits(sig.start, sig.length, sig.byte_order)
    assert {b for b in range(64) if mask[b // 8] >> (b % 8) & 1} == set(bits)
    value = 0b1011 if sig.length >= 4 else 1
    raw = bytes(msg.encode({s.name: 0 for s in msg.signals} | {signal: value}, scaling=False))
    assert read_field(raw, bits) == value


def test_autosar_p1_needs_a_byte_aligned_8_bit_checksum_and_a_data_id() -> None:
    with pytest.raises(MatrixError, match=r"e2e\.EOL_Cmd_A: autosar_p1 needs a data_id"):
        matrix(EOL_Cmd_A=E2ESettings("autosar_p1"))
    with pytest.raises(MatrixError, match="byte-aligned 8-bit checksum"):  # a 4-bit field
        CanMatrix(
            DBC, _default_rx(), {}, checksum_signal="Alive",
            e2e={"EOL_Cmd_A": E2ESettings("autosar_p1", 1)},
        )  # fmt: skip
    with pytest.raises(MatrixError, match="no message 'Nope'"):
        matrix(Nope=E2ESettings("none"))


def _load(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "e2e.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_config_per_message_profile(tmp_path: Path) -> None:
    path = _load(
        tmp_path,
        "[can.matrix.e2e.EOL_Cmd_A]\n"
        'profile = "autosar_p1"\ndata_id = 0x0123\nmax_delta_counter = 2\n',
    )
    cfg = load_config(path)
    e = cfg.can.matrix.e2e["EOL_Cmd_A"]
    assert (e.profile, e.data_id, e.max_delta_counter) == ("autosar_p1", 0x0123, 2)
    m = build_matrix(cfg, load_bench_params(cfg, path), str(path))
    assert m.receive_frame(0x201, BODY + b"\x28", 0.0)
    assert m.receive_frame(0x201, cmd_a(5, data_id=0x0123), 0.01)  # a step of 2
    assert not m.receive_frame(0x201, cmd_a(8, data_id=0x0123), 0.02)  # a step of 3
    assert m.counters.wrong_sequence == 1


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ('profile = "autosar_p1"', "can.matrix.e2e.EOL_Cmd_A", "data_id"),
        ('profile = "crc8"', "can.matrix.e2e.EOL_Cmd_A.profile", "autosar_p1"),
        ("max_delta_counter = 16", "can.matrix.e2e.EOL_Cmd_A.max_delta_counter", "15"),
        ("max_delta_counter = 0", "can.matrix.e2e.EOL_Cmd_A.max_delta_counter", "1"),
        ('profile = "autosar_p1"\ndata_id = 65536', "can.matrix.e2e.EOL_Cmd_A.data_id", "65535"),
        ('profile = "none"\ndata_id = 1', "can.matrix.e2e.EOL_Cmd_A", "data_id"),
        ("crc = 1", "can.matrix.e2e.EOL_Cmd_A.crc", "xtra"),
    ],
)
def test_config_errors_name_the_field(tmp_path: Path, text: str, field: str, reason: str) -> None:
    path = _load(tmp_path, f"[can.matrix.e2e.EOL_Cmd_A]\n{text}\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.field == field
    assert reason in info.value.line()


def test_config_unknown_message_is_a_config_error(tmp_path: Path) -> None:
    path = _load(tmp_path, '[can.matrix.e2e.Nope]\nprofile = "none"\n')
    cfg = load_config(path)
    with pytest.raises(ConfigError, match="no message 'Nope'"):
        build_matrix(cfg, load_bench_params(cfg, path), str(path))


@given(st.binary(max_size=16))
def test_the_table_crc_is_crccheck_s_crc8_sae_j1850(data: bytes) -> None:
    assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


def _write_bit_by_bit(data: bytes, bits: tuple[int, ...], value: int) -> bytes:
    out = bytearray(data)
    for i, b in enumerate(bits):
        if (value >> i) & 1:
            out[b // 8] |= 1 << (b % 8)
        else:
            out[b // 8] &= ~(1 << (b % 8)) & 0xFF
    return bytes(out)


@given(
    st.binary(min_size=8, max_size=8),
    st.integers(0, 63),
    st.integers(1, 16),
    st.sampled_from(["little_endian", "big_endian"]),
    st.integers(0, 0xFFFF),
)
def test_write_field_sets_exactly_the_field_s_bits(
    data: bytes, start: int, length: int, order: str, value: int
) -> None:
    bits = field_bits(start, length, order)
    if not bits or min(bits) < 0 or max(bits) > 63:
        return
    got = write_field(data, bits, value)
    assert got == _write_bit_by_bit(data, bits, value)
    assert read_field(got, bits) == value & ((1 << length) - 1)
