"""The communication matrix: E2E checks, freshness, cyclic TX, a second DBC by config only."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import can
import cantools
import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.server import _default_rx, _default_tx
from bench_server.config.station import build_matrix
from bench_server.io.can_endpoint import CanEndpoint
from bench_server.io.can_matrix import CanMatrix, MatrixError, crc8, encode_command
from bench_server.plant.kernel import FastBench
from tests.helpers.bench import HandBench

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "configs" / "tcu_eol.dbc"
ALT = ROOT / "tests" / "data" / "alt_tcu.dbc"


def frame(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


@pytest.fixture
def matrix() -> CanMatrix:
    return CanMatrix(DBC, _default_rx(), _default_tx())


def cmd_frames(m: CanMatrix, counter: int, bar: float = 12.0) -> list[can.Message]:
    a = encode_command(
        m,
        "EOL_Cmd_A",
        {"PCmd_B08": 0.0, "PCmd_B05": bar, "PCmd_B06": bar, "EolModeReq": 1},
        counter,
    )
    b = encode_command(m, "EOL_Cmd_B", {"PCmd_K81": bar, "PumpEnable": 1}, counter)
    return [frame(0x201, a), frame(0x202, b)]


def test_shipped_dbc_equals_the_built_in_one() -> None:
    assert (
        DBC.read_bytes() == (ROOT / "bench_server" / "config" / "data" / "tcu_eol.dbc").read_bytes()
    )


def test_valid_commands_decode_and_go_stale(matrix: CanMatrix) -> None:
    for f in cmd_frames(matrix, 1):
        assert matrix.receive(f, 0.0)
    cmd = matrix.command(0.005)
    assert cmd is not None
    assert cmd["pressure_bar.B05"] == pytest.approx(12.0)
    assert cmd["pressure_bar.K81"] == pytest.approx(12.0)
    assert cmd["pressure_bar.K27"] == 0.0
    assert cmd["pump_enable"] == 1.0
    assert matrix.command(0.029) is not None  # 3 x 10 ms
    assert matrix.command(0.031) is None


def test_one_missing_message_means_no_command(matrix: CanMatrix) -> None:
    matrix.receive(cmd_frames(matrix, 1)[0], 0.0)
    assert matrix.command(0.001) is None


def test_bad_checksum_dlc_and_stale_counter_are_rejected(matrix: CanMatrix) -> None:
    good = cmd_frames(matrix, 5)[0]
    bad = bytearray(good.data)
    bad[0] ^= 0x01
    assert not matrix.receive(frame(0x201, bytes(bad)), 0.0)
    assert matrix.counters.bad_checksum == 1
    assert not matrix.receive(frame(0x201, bytes(good.data[:7])), 0.0)
    assert matrix.counters.bad_dlc == 1
    assert matrix.receive(good, 0.0)
    assert not matrix.receive(good, 0.001)  # same alive counter again
    assert matrix.counters.stale_counter == 1
    assert matrix.receive(cmd_frames(matrix, 9)[0], 0.002)  # a jump: accepted, counted
    assert matrix.counters.counter_jumps == 1


def test_cyclic_tx_periods_counters_and_checksums(matrix: CanMatrix) -> None:
    values = {name: 1.0 for name in _default_tx()} | {"w_in_rpm": 2211.0, "pressure_bar.K27": 7.5}
    sent: dict[int, list[bytes]] = {}
    for k in range(200):  # 200 ms of 1 ms cycles
        for fid, data in matrix.due(k * 1e-3, values.__getitem__):
            sent.setdefault(fid, []).append(data)
    assert {fid: len(v) for fid, v in sent.items()} == {0x181: 20, 0x182: 20, 0x183: 20, 0x184: 2}
    db = cantools.database.load_file(str(DBC))
    speeds = [db.decode_message(0x181, d) for d in sent[0x181]]
    assert [s["Alive"] for s in speeds[:17]] == [*range(16), 0]
    assert speeds[0]["W_In"] == pytest.approx(2211.0)
    for fid, frames in sent.items():
        for d in frames:
            zeroed = dict(db.decode_message(fid, d, decode_choices=False))
            crc = zeroed.pop("Checksum")
            assert crc == crc8(
                db.get_message_by_frame_id(fid).encode({**zeroed, "Checksum": 0}), fid
            )
    assert db.decode_message(0x183, sent[0x183][0])["P_K27"] == pytest.approx(7.5)


def test_mapping_errors_name_the_signal() -> None:
    with pytest.raises(MatrixError, match="no signal 'Nope'"):
        CanMatrix(DBC, {"pressure_bar.B08": "EOL_Cmd_A.Nope"}, {})
    with pytest.raises(MatrixError, match="no message 'Missing'"):
        CanMatrix(DBC, {}, {"gear": "Missing.Gear"})


ALT_RX = {
    f"pressure_bar.{e}": f"Pruefstand_Soll.Soll_{e}"
    for e in ("B08", "B05", "B06", "K81", "K38", "K27")
}
ALT_TX = {
    "w_in_rpm": "GS_Status.Eingang",
    "w_out_rpm": "GS_Status.Ausgang",
    "pressure_bar.K27": "GS_Druck.Druck_K27",
    "pressure_bar.B06": "GS_Druck.Druck_B06",
}


def test_a_differently_laid_out_dbc_needs_only_configuration(tmp_path: Path) -> None:
    """Commands and status over the alternative DBC, through the server's own cycle.

    The server is stepped cycle by cycle (as ``bench-server run`` does at 1 kHz) with its real
    CAN endpoint on a virtual bus: the tester's 20 ms command frames go out every 20 cycles,
    each one queued by the endpoint before the next cycle, so the freshness and command
    timeouts are met or missed on the cycle clock, never by a late thread.
    """
    cfg_file = tmp_path / "alt.toml"
    lines = ["[can]", f'channel = "alt-{uuid.uuid4().hex}"', "[can.matrix]"]
    lines += [
        f'dbc_file = "{ALT}"',
        'counter_signal = "Cnt"',
        'checksum_signal = "Crc"',
        "[can.matrix.rx]",
    ]
    lines += [f'"{k}" = "{v}"' for k, v in ALT_RX.items()]
    lines += ["[can.matrix.tx]"] + [f'"{k}" = "{v}"' for k, v in ALT_TX.items()]
    cfg_file.write_text("\n".join(lines) + "\n")
    cfg = load_config(cfg_file)
    params = load_bench_params(cfg, cfg_file)
    ep = CanEndpoint(cfg.can.interface, cfg.can.channel)
    ep.start()
    srv = HandBench(
        cfg, params, FastBench(params), can=ep, matrix=build_matrix(cfg, params, str(cfg_file))
    )
    bus = can.Bus(interface="virtual", channel=cfg.can.channel)
    m = CanMatrix(ALT, ALT_RX, ALT_TX, "Cnt", "Crc")
    db = m.db
    period = round(db.get_message_by_name("Pruefstand_Soll").cycle_time / 1000 / params.cycle_s)
    soll = {
        "Soll_B08": 0,
        "Soll_B05": 12,
        "Soll_B06": 12,
        "Soll_K81": 0,
        "Soll_K38": 0,
        "Soll_K27": 12,
    }
    seen: dict[str, float] = {}

    def send(data: bytes) -> None:  # and wait until the endpoint has it (a deadline only)
        want = ep.counters.rx + 1
        bus.send(can.Message(arbitration_id=0x600, data=data, is_extended_id=False))
        end = time.monotonic() + 30.0
        while ep.counters.rx < want:
            assert time.monotonic() < end, "the endpoint did not receive the frame"
            time.sleep(0.0005)

    def cycle(k: int) -> None:
        srv.cycle(k)
        while (msg := bus.recv(0.0)) is not None:  # the virtual bus delivers a send at once
            if msg.arbitration_id == 0x500:
                st = db.decode_message(0x500, msg.data)
                seen["w_in_rpm"], seen["w_out_rpm"] = st["Eingang"], st["Ausgang"]
            elif msg.arbitration_id == 0x501:
                seen["p_k27"] = db.decode_message(0x501, msg.data)["Druck_K27"]

    try:
        bad = bytearray(encode_command(m, "Pruefstand_Soll", soll, 0))
        bad[3] ^= 0xFF
        send(bytes(bad))
        sent = 0
        for k in range(3000):  # 3 s of commands
            if k % period == 0:
                sent += 1
                send(encode_command(m, "Pruefstand_Soll", soll, sent))
                k_last = k
            cycle(k)
        status = srv.status()
        timed_out_at = None
        for k in range(3000, 3200):  # no command frames any more
            cycle(k)
            if srv.station.tcu.timed_out:
                timed_out_at = k
                break
        after = srv.status()
    finally:
        bus.shutdown()
        ep.close()
    # 4th gear (B05 + B06 + K27) commanded over CAN: the input turns at 4th-gear speed
    r4 = float(params.train.gears["4"].ratio)
    assert seen["w_in_rpm"] / seen["w_out_rpm"] == pytest.approx(r4, rel=5e-3)
    assert seen["p_k27"] == pytest.approx(12.0, abs=0.1)  # S3: holding the commanded p_set
    assert status["tcu"]["gear"] == "4"
    assert status["can"]["matrix"]["rx_ok"] == sent  # every good frame, the bad one not
    assert status["can"]["matrix"]["bad_checksum"] == 1
    assert status["tcu"]["command_timed_out"] is False
    # stale after 3 periods without a frame, then the TCU's command timeout: to the cycle
    stale = round(cfg.can.matrix.timeout_cycles * period)
    stale += round(cfg.tcu.command_timeout_s / params.cycle_s)
    assert timed_out_at == k_last + stale + 1
    assert after["tcu"]["command_timed_out"] is True  # safe state ...
    assert set(after["inputs"]["pressure_command_bar"].values()) == {0.0}
    assert after["tcu"]["dtcs"]["C10087"] & 0x09 == 0x09  # ... and DTC failed + confirmed
