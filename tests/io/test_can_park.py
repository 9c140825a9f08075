"""Park-by-wire over CAN and the PLC: exact bytes of the new signals, and the closed loop."""

from __future__ import annotations

import struct
from pathlib import Path

import cantools
import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.server import _default_rx, _default_tx
from bench_server.config.station import build_matrix, station_parts
from bench_server.core.image import Table
from bench_server.io.can_matrix import CanMatrix, crc8, encode_command
from bench_server.plant.kernel import FastBench
from bench_server.station import Station
from bench_server.station.requests import Reset

DBC = Path(__file__).resolve().parents[2] / "configs" / "tcu_eol.dbc"
ID_CMD_A, ID_CMD_B, ID_STATUS = 0x201, 0x202, 0x184


@pytest.fixture
def matrix() -> CanMatrix:
    return CanMatrix(DBC, _default_rx(), _default_tx())


def test_park_request_bytes_in_eol_cmd_b(matrix: CanMatrix) -> None:
    """ParkReq is bit 37 (byte 4, bit 5), next to PumpEnable (bit 36); E2E as before."""
    p = encode_command(matrix, "EOL_Cmd_B", {"PumpEnable": 1, "ParkReq": 1}, 3)
    not_p = encode_command(matrix, "EOL_Cmd_B", {"PumpEnable": 1, "ParkReq": 0}, 3)
    assert p == bytes.fromhex("00000000300003da")
    assert not_p == bytes.fromhex("00000000100003f2")
    assert p[7] == crc8(p[:7] + b"\x00", ID_CMD_B)  # CRC-8/SAE-J1850 over payload + id
    a = encode_command(matrix, "EOL_Cmd_A", {"EolModeReq": 1}, 3)
    assert matrix.receive_frame(ID_CMD_A, a, 0.0)
    assert matrix.receive_frame(ID_CMD_B, p, 0.0)
    cmd = matrix.command(0.001)
    assert cmd is not None
    assert cmd["park_request"] == 1.0
    bad = bytearray(p)
    bad[4] ^= 0x20  # flip ParkReq without a new checksum: refused
    assert not matrix.receive_frame(ID_CMD_B, bytes(bad), 0.002)


def test_park_status_bytes_in_tcu_status(matrix: CanMatrix) -> None:
    """ParkState bits 2-3, ParkEngaged bit 4 (byte 0 with EolMode), ParkRatchets byte 3."""
    values = dict.fromkeys(_default_tx(), 0.0) | {
        "eol_mode": 1.0, "session": 3.0, "park_state": 3.0, "park_engaged": 1.0,
        "park_ratchets": 7.0,
    }  # fmt: skip
    frames = dict(matrix.due(0.0, values.__getitem__))
    assert frames[ID_STATUS] == bytes.fromhex("1d0300070000003f")


def _station() -> Station:
    cfg = load_config(None, {"park_lock.enabled": (True, "--park")})
    params = load_bench_params(cfg)
    mx = build_matrix(cfg, params, None)
    return Station(station_parts(cfg, params, FastBench(params), None, mx, True))


def _cycles(st: Station, ks: range, status: list[bytes]) -> None:
    mx = st.matrix
    assert mx is not None
    for k in ks:
        c = k % 16
        st.receive(ID_CMD_A, encode_command(mx, "EOL_Cmd_A", {"EolModeReq": 1}, c))
        st.receive(ID_CMD_B, encode_command(mx, "EOL_Cmd_B", {"PumpEnable": 1, "ParkReq": 1}, c))
        status += [d for fid, d in st.tx_due() if fid == ID_STATUS]
        st.cycle(k)


def test_p_over_can_ratchets_rolling_engages_at_rest_and_reports_it() -> None:
    st = _station()
    db = cantools.database.load_file(str(DBC))
    status: list[bytes] = []
    _cycles(st, range(150), status)  # the [start] state: the output turns at 100 rad/s
    assert st.inputs.park_request
    assert st.last is not None
    assert not st.last.park_engaged
    assert st.last.park_ratchet_count > 10
    rolling = db.decode_message(ID_STATUS, status[-1], decode_choices=False)
    assert rolling["ParkRatchets"] > 0
    assert rolling["ParkEngaged"] == 0
    st.apply(Reset(gear=None, output_speed_rad_s=0.0))  # at rest: the pawl seats
    _cycles(st, range(150, 400), status)
    assert st.last is not None
    assert st.last.park_engaged
    last = db.decode_message(ID_STATUS, status[-1], decode_choices=False)
    assert (last["ParkState"], last["ParkEngaged"]) == (3, 1)
    assert last["ParkRatchets"] == 0  # the reset cleared the count
    img = st.image
    assert img is not None
    assert img.read(Table.DISCRETE_INPUT, 2, 1) == [1]  # park_engaged
    words = img.read(Table.INPUT, 26, 2)
    assert isinstance(words, list)
    (torque,) = struct.unpack(">f", struct.pack(">HH", *words))
    assert torque == pytest.approx(st.last.park_torque_nm, abs=1e-3)
    assert img.check_write(Table.INPUT, 26, [0, 0]) is not None  # read-only


def test_park_request_by_control_keeps_the_pressures() -> None:
    st = _station()
    st.set_param("pressure_bar.K81", 3.0)
    st.set_param("park_request", True)
    assert st.tcu.command is not None
    assert st.tcu.command.park_request
    assert st.tcu.commanded_bar()[st.params.train.element_names.index("K81")] == 3.0
    st.set_param("pressure_bar.K81", 4.0)
    assert st.tcu.park_request()  # a pressure command keeps P
