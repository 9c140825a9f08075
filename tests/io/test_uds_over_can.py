"""udsoncan's real client over can-isotp against the running server (python-can virtual bus)."""

from __future__ import annotations

import socket
import threading
import uuid
from typing import Any

import can
import isotp
import pytest
import udsoncan
import zmq
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException

from bench_server.app import run_server
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params

MASK = 0x5A3C96E1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def raw(conn: Any, payload: bytes) -> udsoncan.Response:
    """One request over the real ISO-TP connection, parsed by udsoncan."""
    conn.empty_rxqueue()
    conn.send(payload)
    return udsoncan.Response.from_payload(conn.wait_frame(timeout=2.0))


def nrc_sweep(conn: Any) -> dict[str, int]:
    """Every NRC path of the server, answered over ISO-TP and parsed by udsoncan."""
    seq = [
        ("11 unknown service", b"\x85\x00"),
        ("12 bad sub-function", b"\x11\x07"),
        ("13 bad length", b"\x3e"),
        ("31 out of range", b"\x22\x12\x34"),
        ("24 key before seed", b"\x27\x02\x00\x00\x00\x00"),
        ("35 invalid key", None),
        ("35 invalid key again", None),
        ("36 exceeded attempts", None),
        ("37 delay not expired", b"\x27\x01"),
        ("33 locked", b"\x2f\x02\x01\x03\x0b\xb8"),
        ("7E EOL from default", b"\x10\x01"),  # first back to default (positive) ...
        ("7E EOL from default ", b"\x10\x40"),
        ("7F service not in session", b"\x27\x01"),
    ]
    out: dict[str, int] = {}
    raw(conn, b"\x10\x03")  # extended, locked
    seed = raw(conn, b"\x27\x01").data[1:5]
    key = (int.from_bytes(seed, "big") ^ MASK).to_bytes(4, "big")
    assert raw(conn, b"\x27\x02" + key).positive
    # unlocked: the routine's own condition check (the TCU is in 3rd gear, not 5th)
    resp = raw(conn, b"\x31\x01\x02\x01\x05\x06\x00\xfa")
    out["22 conditions (not in 5th gear)"] = int(resp.code)
    raw(conn, b"\x10\x03")  # re-entering the session relocks
    for name, payload in seq:
        if payload is None:  # a wrong key for a fresh seed
            seed = raw(conn, b"\x27\x01").data[1:5]
            bad = (int.from_bytes(seed, "big") ^ MASK ^ 1).to_bytes(4, "big")
            payload = b"\x27\x02" + bad
        resp = raw(conn, payload)
        out[name] = 0 if resp.positive else int(resp.code)
    return out


def client_session(channel: str, control: str, results: dict[str, Any]) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(bus, [])
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9)
    params = {"blocking_send": True, "stmin": 0, "blocksize": 4}
    stack = isotp.NotifierBasedCanStack(bus, notifier, address=address, params=params)
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["p2_timeout"] = 2.0
    cfg["p2_star_timeout"] = 8.0
    cfg["data_identifiers"] = {
        0xF190: udsoncan.AsciiCodec(17),
        0xF18C: udsoncan.AsciiCodec(13),
        0x0102: ">HHHHHH",
        0x0101: ">ii",
        0x1234: ">H",  # unknown to the server: must answer 0x31
    }
    cfg["input_output"] = {0x0201 + k: ">H" for k in range(6)}
    cfg["security_algo"] = lambda level, seed, params: (
        int.from_bytes(seed, "big") ^ MASK
    ).to_bytes(4, "big")
    try:
        with Client(PythonIsoTpConnection(stack), config=cfg) as client:
            results["vin"] = client.read_data_by_identifier(0xF190).service_data.values[0xF190]
            speeds = client.read_data_by_identifier(0x0101).service_data.values[0x0101]
            results["w_out_mrad_s"] = speeds[1]
            try:
                client.read_data_by_identifier(0x1234)
            except NegativeResponseException as err:
                results["nrc_unknown_did"] = err.response.code
            try:
                client.io_control(0x0206, control_param=3, values=[8000])
            except NegativeResponseException as err:
                results["nrc_io_default"] = err.response.code
            client.change_session(3)
            client.unlock_security_access(1)
            resp = client.io_control(0x0201, control_param=3, values=[3000])  # B08 at 3 bar
            results["io_echo"] = resp.get_payload()
            client.io_control(0x0201, control_param=0)  # return control to the ECU
            resp = client.start_routine(0x0201, data=bytes((3, 4, 0, 250)))  # 3 -> 4, tau 250
            results["routine"] = resp.get_payload()
            results["pressures"] = client.read_data_by_identifier(0x0102).service_data.values[
                0x0102
            ]
            client.tester_present()
            dtcs = client.get_dtc_by_status_mask(0x08)
            results["dtc_count"] = len(dtcs.service_data.dtcs)
            results["dtc_number"] = client.get_number_of_dtc_by_status_mask(
                0x08
            ).service_data.dtc_count
            client.clear_dtc(0xFFFFFF)
            client.change_session(0x40)  # EOL session (from extended), relocks
            client.unlock_security_access(1)
            client.write_data_by_identifier(0xF190, "WDD2050001A999999")
            results["vin_written"] = client.read_data_by_identifier(0xF190).service_data.values[
                0xF190
            ]
            results["nrcs"] = nrc_sweep(client.conn)
            client.ecu_reset(1)
            results["ok"] = True
    except Exception as err:  # reported by the test
        results["error"] = f"{type(err).__name__}: {err}"
    finally:
        notifier.stop()
        bus.shutdown()
        req = zmq.Context.instance().socket(zmq.REQ)
        req.setsockopt(zmq.LINGER, 0)
        req.setsockopt(zmq.RCVTIMEO, 5000)
        req.connect(control)
        req.send_json({"cmd": "stop"})
        req.recv_json()
        req.close(0)


def test_udsoncan_client_over_isotp(tmp_path) -> None:
    channel = f"uds-{uuid.uuid4().hex}"
    control = f"tcp://127.0.0.1:{free_port()}"
    cfg = load_config(
        None,
        {
            "can.channel": (channel, "test"),
            "runtime.processes": ("single", "test"),  # the tester's virtual bus is here
            "control.endpoint": (control, "test"),
            "telemetry.enabled": (False, "test"),
            "modbus.port": (0, "test"),
            "socketcand.port": (0, "test"),
            "opcua.enabled": (False, "test"),
        },
    )
    params = load_bench_params(cfg)
    results: dict[str, Any] = {}
    thread = threading.Timer(1.0, client_session, args=(channel, control, results))
    thread.start()
    result = run_server(cfg, params, str(tmp_path / "t.bstl"), 60.0)
    thread.join(30)
    assert result.exit_code == 0, result.error
    assert results.get("ok"), results.get("error")
    assert results["vin"] == "WDD2050001A000001"  # multi-frame response with flow control
    assert results["w_out_mrad_s"] == pytest.approx(100_000, rel=0.02)
    assert results["nrc_unknown_did"] == 0x31
    assert results["nrc_io_default"] == 0x7F
    assert results["io_echo"][:4] == b"\x6f\x02\x01\x03"
    routine = results["routine"]
    assert routine[:4] == b"\x71\x01\x02\x01"
    assert routine[4] == 0  # synchronised
    assert 300 < int.from_bytes(routine[5:7], "big") < 700
    assert results["dtc_count"] == results["dtc_number"]
    assert results["vin_written"] == "WDD2050001A999999"  # 0x2E in the EOL session
    nrcs = results["nrcs"]
    expected = {
        "11 unknown service": 0x11, "12 bad sub-function": 0x12, "13 bad length": 0x13,
        "31 out of range": 0x31, "24 key before seed": 0x24, "35 invalid key": 0x35,
        "35 invalid key again": 0x35, "36 exceeded attempts": 0x36, "37 delay not expired": 0x37,
        "33 locked": 0x33, "22 conditions (not in 5th gear)": 0x22, "7E EOL from default": 0,
        "7E EOL from default ": 0x7E, "7F service not in session": 0x7F,
    }  # fmt: skip
    assert nrcs == expected
