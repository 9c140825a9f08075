"""The station's audit trail, stepped by hand, and the events endpoint that writes it out."""

from __future__ import annotations

import asyncio
import json
from typing import TYPE_CHECKING, Any

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix, station_parts
from bench_server.io import endpoint
from bench_server.io.can_matrix import encode_command
from bench_server.io.events import EventsKind
from bench_server.plant.kernel import FastBench
from bench_server.station import Station
from bench_server.station.requests import Reset, SetParam
from tests.helpers import scopes

if TYPE_CHECKING:
    from pathlib import Path

    from bench_server.plant.bench import BenchParams

ID_CMD_A, ID_CMD_B = 0x201, 0x202


@pytest.fixture(scope=scopes.session)
def params() -> BenchParams:
    return load_bench_params(load_config())


@pytest.fixture
def station(params: BenchParams) -> Station:
    cfg = load_config()
    mx = build_matrix(cfg, params, None)
    return Station(station_parts(cfg, params, FastBench(params), None, mx, True))


def entries(st: Station) -> list[tuple[float, str, dict[str, Any]]]:
    """The trail with its times rounded to whole microseconds (they add up 1 ms steps)."""
    return [(round(t, 6), kind, f) for t, kind, f in st.audit]


def send(st: Station, k: int, k81_bar: float) -> None:
    mx = st.matrix
    assert mx is not None
    st.receive(ID_CMD_A, encode_command(mx, "EOL_Cmd_A", {"EolModeReq": 1}, k))
    st.receive(ID_CMD_B, encode_command(mx, "EOL_Cmd_B", {"PumpEnable": 1, "PCmd_K81": k81_bar}, k))


def test_writes_name_their_source_and_the_value_the_plc_took(station: Station) -> None:
    station.cycle(0)
    station.audit.clear()  # the start-up events (at_speed)
    station.write("heartbeat", 7.0, "modbus")
    station.write("estop", 1.0, "opcua")
    station.apply(SetParam(name="input_torque_nm", value=60))
    station.apply(Reset(gear="4", output_speed_rad_s=50.0))  # a set point written, too
    station.apply(SetParam(name="gear", value="3"))  # a TCU command, not the PLC's
    assert entries(station) == [
        (0.001, "write", {"source": "modbus", "tag": "heartbeat", "value": 7}),
        (0.001, "write", {"source": "opcua", "tag": "estop", "value": True}),
        (0.001, "write", {"source": "control", "tag": "input_torque_set_nm", "value": 60.0}),
        (0.001, "write", {"source": "control", "tag": "output_speed_set_rad_s", "value": 50.0}),
    ]
    assert type(station.audit[0][2]["value"]) is int


def test_the_bench_raises_its_events_at_their_cycle(station: Station) -> None:
    station.cycle(0)  # no plant outputs yet: not at speed
    station.cycle(1)  # at 100 rad/s in 3rd, the [start] state, as the TCU and PLC see it
    assert entries(station) == [
        (0.001, "event", {"name": "at_speed"}),
        (0.001, "event", {"name": "gear:3"}),
    ]
    station.audit.clear()
    station.write("estop", 1.0, "modbus")
    for k in range(2, 5):
        station.cycle(k)
    assert entries(station) == [
        (0.002, "write", {"source": "modbus", "tag": "estop", "value": True}),
        (0.002, "event", {"name": "plc_mode:ESTOP"}),
        (0.002, "event", {"name": "plc_fault:ESTOP"}),
    ]


def test_can_commands_are_logged_when_they_change_and_a_timeout_when_they_stop(
    station: Station,
) -> None:
    for k in range(20):
        send(station, k, 0.0 if k < 10 else 3.5)
        station.cycle(k)
    first = [e for e in entries(station) if e[1] == "can_cmd"]
    assert first[:9] == [
        (0.0, "can_cmd", {"signal": f"pressure_bar.{n}", "value": 0.0})
        for n in ("B08", "B05", "B06", "K81", "K38", "K27")
    ] + [
        (0.0, "can_cmd", {"signal": "pump_enable", "value": 1.0}),
        (0.0, "can_cmd", {"signal": "eol_mode", "value": 1.0}),
        (0.0, "can_cmd", {"signal": "park_request", "value": 0.0}),
    ]
    assert first[9:] == [(0.01, "can_cmd", {"signal": "pressure_bar.K81", "value": 3.5})]
    station.audit.clear()
    timed_out = []
    for k in range(20, 100):  # no more frames: stale after 30 ms, the TCU's timeout 30 ms later
        t = round(station.t_s, 6)
        station.cycle(k)
        timed_out += [t] if station.tcu.timed_out else []
    assert 0.077 <= timed_out[0] <= 0.08
    timeouts = [e for e in entries(station) if e[2].get("name") == "tcu_timeout"]
    assert timeouts == [(timed_out[0], "event", {"name": "tcu_timeout"})]  # once, at its cycle
    assert [e for e in entries(station) if e[1] == "can_cmd"] == []
    assert station.tcu.timed_out


def test_uds_requests_with_their_identifiers_and_response(station: Station) -> None:
    station.uds_request(b"\x10\x03")  # extended session: positive 0x50
    station.uds_request(b"\x31\x01\x02\x01")  # a routine, locked: negative 0x7F
    station.uds_request(b"\x22\xf1\x90")  # the VIN: positive 0x62
    station.uds_request(b"\x3e\x80")  # tester present, no response wanted
    assert entries(station) == [
        (0.0, "uds", {"sid": 0x10, "did": None, "routine": None, "sub": 3, "response": 0x50}),
        (0.0, "uds", {"sid": 0x31, "did": None, "routine": 0x0201, "sub": 1, "response": 0x7F}),
        (0.0, "uds", {"sid": 0x22, "did": 0xF190, "routine": None, "sub": None, "response": 0x62}),
        (0.0, "uds", {"sid": 0x3E, "did": None, "routine": None, "sub": 0, "response": None}),
    ]


def test_a_quiet_cycle_adds_nothing(station: Station) -> None:
    for k in range(50):
        station.cycle(k)
    assert len(station.audit) == 2  # at_speed and gear:3 at 1 ms, then nothing
    assert station.audit.maxlen == 200_000


def test_the_events_endpoint_moves_the_trail_to_both_files_and_loses_nothing_on_close(
    station: Station, tmp_path: Path
) -> None:
    cfg = load_config(None, {"record.dir": (str(tmp_path / "rec"), "t")})
    (tmp_path / "rec").mkdir()
    log = str(tmp_path / "t.bstl")
    assert endpoint.enabled(cfg, log)[-1] == "events"
    ctx = endpoint.EndpointContext(cfg, station, None, lambda: None, dict, timing_log=log)
    ctx.due = lambda: 1000.0 + station.t_s  # wall clock 1000 s at t_s = 0
    ep = EventsKind(ctx)
    asyncio.run(ep.open())
    for k in range(3):
        station.cycle(k)
        ep.emit(station, k)
    assert len(station.audit) == 0  # moved
    station.write("heartbeat", 1.0, "modbus")
    fault = {"name": "lag", "endpoint": "can", "kind": "delay"}  # as the fault layer adds it
    station.audit.append((0.003, "fault_start", fault))
    asyncio.run(ep.close())  # after the last cycle: what is left is written too
    want = [
        {"kind": "header", "version": 1, "cycle_s": 0.001, "t0_unix_ns": 1000 * 10**9},
        {"t_s": 0.001, "kind": "event", "name": "at_speed"},
        {"t_s": 0.001, "kind": "event", "name": "gear:3"},
        {"t_s": 0.003, "kind": "write", "source": "modbus", "tag": "heartbeat", "value": 1},
        {"t_s": 0.003, "kind": "fault_start", "name": "lag", "endpoint": "can", "kind_": "delay"},
    ]
    for path in (tmp_path / "t.bstl.events.jsonl", tmp_path / "rec" / "events.jsonl"):
        text = path.read_text()
        assert text.endswith("\n")
        assert [json.loads(line) for line in text.splitlines()] == want
    assert ep.status() == {
        "files": [f"{log}.events.jsonl", str(tmp_path / "rec" / "events.jsonl")],
        "lines": 5,
        "error": None,
    }
