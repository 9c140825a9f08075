"""The web HMI's HTTP API and WebSocket stream, against a running ``bench-server run``.

aiohttp's client on loopback: the run's facts, the stream's messages and their rates in
cycles, the values against the control socket and the telemetry, the token on every control
action (403 and nothing changes without it), cross-site WebSockets refused, and a browser that
stops reading: its queue stays bounded and drops, the others go on.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import socket
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

import aiohttp
import pytest
import zmq

from bench_server.benchmarks.common import free_port
from bench_server.benchmarks.hmi_bench import stalled_client
from bench_server.config.loader import load_config
from bench_server.config.plc import load_tag_map
from bench_server.io.hmi_endpoint import TOKEN_HEADER
from tests.helpers.hmi import HmiBench, hmi_bench
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[HmiBench]:
    with hmi_bench(tmp_path_factory.mktemp("hmi"), "queue_messages = 20\n") as b:
        yield b


async def _get(url: str) -> tuple[int, Any]:
    async with aiohttp.ClientSession() as s, s.get(url) as r:
        body = await r.text()
        return r.status, json.loads(body) if r.content_type == "application/json" else body


async def _post(url: str, body: bytes, token: str | None) -> tuple[int, dict[str, Any]]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers[TOKEN_HEADER] = token
    async with aiohttp.ClientSession() as s, s.post(url, data=body, headers=headers) as r:
        return r.status, await r.json()


def get(b: HmiBench, path: str) -> tuple[int, Any]:
    return asyncio.run(_get(b.url + path))


def post(b: HmiBench, cmd: dict[str, Any] | bytes, token: str | None = "") -> tuple[int, Any]:
    body = cmd if isinstance(cmd, bytes) else json.dumps(cmd).encode()
    return asyncio.run(_post(b.url + "api/control", body, b.token if token == "" else token))


async def _collect(url: str, seconds: float, headers: dict[str, str] | None = None) -> list[Any]:
    out: list[Any] = []
    async with aiohttp.ClientSession() as s, s.ws_connect(url + "ws", headers=headers) as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                msg = await ws.receive(timeout=left)
            except TimeoutError:
                break
            out.append(json.loads(msg.data))
    return out


def collect(b: HmiBench, seconds: float) -> list[dict[str, Any]]:
    return asyncio.run(_collect(b.url, seconds))


def test_info_describes_this_run(bench: HmiBench) -> None:
    status, doc = get(bench, "api/info")
    assert status == 200
    cfg = load_config()
    assert doc["elements"] == ["B08", "B05", "B06", "K81", "K38", "K27"]
    assert [t["name"] for t in doc["tags"]] == [t.name for t in load_tag_map()]
    first = doc["tags"][0]
    assert first == {
        "name": "power_on", "kind": "command", "type": "BOOL", "unit": "", "writable": True,
        "modbus": "coil 0", "s7": "DB1.DBX0.0", "opcua": "s=power_on", "scale": 1.0,
        "min": None, "max": None,
    }  # fmt: skip
    assert {m["id"] for m in doc["dbc"]} >= {"0x181", "0x182", "0x183", "0x184", "0x201"}
    assert doc["limits"]["max_input_speed_rad_s"] == cfg.plc.max_input_speed_rad_s
    assert doc["rate_hz"] == 50.0
    assert doc["cycle_hz"] == 1000.0
    assert doc["status_bits"]["HEARTBEAT"] == 0x40
    assert "hmi" not in doc["endpoints"]
    assert doc["endpoints"]["control"] == bench.ctl


def test_the_stream_samples_every_20th_cycle_and_times_every_cycle(bench: HmiBench) -> None:
    msgs = collect(bench, 2.5)
    samples = [m for m in msgs if m["type"] == "sample"]
    timing = [m for m in msgs if m["type"] == "timing"]
    assert {m["type"] for m in msgs} >= {"sample", "timing", "status"}
    ks = [m["k"] for m in samples]
    assert all(k % 20 == 0 for k in ks)  # 50 Hz at 1 kHz
    assert all(b - a == 20 for a, b in itertools.pairwise(ks))  # none dropped
    assert all(len(m["lat_us"]) == len(m["exec_us"]) == 200 for m in timing)
    assert all(b["k0"] - a["k0"] == 200 for a, b in itertools.pairwise(timing))
    s = samples[-1]
    assert len(s["p"]) == len(s["a"]) == 6
    assert s["gear"] == "3"
    assert set(s["a"]) <= {"S1", "S2", "S3", "S4"}


def test_a_client_gets_only_the_topics_it_asks_for(bench: HmiBench) -> None:
    async def only(query: str, seconds: float) -> list[Any]:
        async with aiohttp.ClientSession() as s, s.ws_connect(bench.url + "ws" + query) as ws:
            out: list[Any] = []
            end = time.monotonic() + seconds
            while (left := end - time.monotonic()) > 0:
                with contextlib.suppress(TimeoutError):
                    out.append(json.loads((await ws.receive(timeout=left)).data))
            return out

    assert {m["type"] for m in asyncio.run(only("?topics=sample", 1.5))} == {"sample"}
    assert {m["type"] for m in asyncio.run(only("?topics=timing,status", 1.5))} == {
        "timing",
        "status",
    }
    with pytest.raises(aiohttp.WSServerHandshakeError) as err:
        asyncio.run(only("?topics=sample,video", 0.1))
    assert err.value.status == 400


def test_paused_samples_equal_status_and_telemetry(bench: HmiBench) -> None:
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"plant")
    sub.setsockopt(zmq.RCVTIMEO, 3000)
    sub.connect(bench.tele)
    bench.request({"cmd": "pause"})
    try:
        st = bench.status()
        time.sleep(0.2)
        samples = [m for m in collect(bench, 0.5) if m["type"] == "sample"]
        for _ in range(3):  # the first messages may predate the subscription
            plant = json.loads(sub.recv_multipart()[1])
    finally:
        bench.request({"cmd": "resume"})
        sub.close(0)
    s = samples[-1]
    assert s["paused"] is True
    assert s["w_out"] == round(st["w_out_rad_s"], 3) == round(plant["w_out_rad_s"], 3)
    assert s["w_in"] == round(st["w_in_rad_s"], 3) == round(plant["w_in_rad_s"], 3)
    assert s["t"] == round(st["sim_time_s"], 4)


def test_control_without_the_token_is_403_and_changes_nothing(bench: HmiBench) -> None:
    before = bench.status()["uut"]["defects"]
    for token in (None, "wrong-token-wrong-token"):
        for cmd in ({"cmd": "pause"}, {"cmd": "inject_fault", "fault": "weak_clutch",
                                       "element": "K81"}):  # fmt: skip
            status, reply = post(bench, cmd, token)
            assert status == 403
            assert reply["ok"] is False
            assert ("no token" if token is None else "wrong token") in reply["error"]
    st = bench.status()
    assert st["state"] == "running"
    assert st["uut"]["defects"] == before
    assert get(bench, "api/control")[0] == 405  # no control over GET
    assert bench.status()["hmi"]["control_refused"] >= 4


def test_control_with_the_token(bench: HmiBench) -> None:
    status, reply = post(bench, {"cmd": "pause"})
    assert status == 200
    assert reply["ok"]
    assert reply["result"]["state"] == "paused"
    assert bench.status()["state"] == "paused"
    assert post(bench, {"cmd": "resume"})[1]["result"]["state"] == "running"
    status, reply = post(bench, {"cmd": "inject_fault", "fault": "weak_clutch", "element": "K81"})
    assert status == 200
    assert bench.status()["uut"]["defects"] == [
        {"kind": "weak_clutch", "element": "K81", "factor": 0.7}
    ]
    assert post(bench, {"cmd": "inject_fault", "fault": "none"})[0] == 200
    assert bench.status()["uut"]["defects"] == []
    fault = {"endpoint": "socketcand", "kind": "delay", "delay_ms": 5.0, "name": "hmi-delay"}
    status, reply = post(bench, {"cmd": "comm_fault", "fault": fault})
    assert status == 200, reply
    faults = bench.status()["faults"]["faults"]
    assert [(f["name"], f["state"]) for f in faults] == [("hmi-delay", "active")]
    assert post(bench, {"cmd": "comm_clear", "name": "*"})[0] == 200
    faults = bench.status()["faults"]["faults"]
    assert [(f["name"], f["state"]) for f in faults] == [("hmi-delay", "ended")]


@pytest.mark.parametrize(
    ("body", "error"),
    [
        ({"cmd": "stop"}, "stop is not an HMI action"),
        ({"cmd": "status"}, "status is not an HMI action"),
        ({"cmd": "set_param", "name": "gear", "value": "4"}, "set_param is not an HMI action"),
        ({"cmd": "inject_fault", "fault": "weak_clutch", "element": "X99"}, "X99"),
        (b"\xff not json", "JSON"),
        ({"cmd": "reset", "gear": "3", "output_speed_rad_s": 1e9}, "output_speed_rad_s"),
    ],
)
def test_refused_control_is_400(bench: HmiBench, body: Any, error: str) -> None:
    status, reply = post(bench, body)
    assert status == 400
    assert reply["ok"] is False
    assert error in reply["error"]
    assert bench.status()["state"] == "running"


def test_a_body_over_64_kib_is_413(bench: HmiBench) -> None:
    async def big() -> int:
        body = b'{"cmd": "pause", "pad": "' + b"x" * 70_000 + b'"}'
        headers = {TOKEN_HEADER: bench.token}
        async with (
            aiohttp.ClientSession() as s,
            s.post(bench.url + "api/control", data=body, headers=headers) as r,
        ):
            return r.status

    assert asyncio.run(big()) == 413
    assert bench.status()["state"] == "running"


def test_cross_site_websocket_is_refused(bench: HmiBench) -> None:
    with pytest.raises(aiohttp.WSServerHandshakeError) as err:
        asyncio.run(_collect(bench.url, 0.2, {"Origin": "http://attacker.example"}))
    assert err.value.status == 403
    host = bench.url.split("/")[2]
    assert asyncio.run(_collect(bench.url, 0.3, {"Origin": f"http://{host}"}))


def test_a_stalled_browser_drops_its_oldest_messages_and_the_others_go_on(
    bench: HmiBench,
) -> None:
    host, port = bench.url.split("/")[2].split(":")
    stalled = stalled_client(host, int(port))
    try:

        def jammed_client() -> dict[str, Any] | None:
            per = bench.status()["hmi"]["per_client"]
            return next((c for c in per if c["dropped"] > 0), None)

        assert wait_for(lambda: jammed_client() is not None, 12.0)
        live = [m for m in collect(bench, 1.5) if m["type"] == "sample"]
        jammed = jammed_client()
        assert jammed is not None
        assert jammed["queued"] <= 20  # queue_messages of this run
        sent = jammed["sent"]
        time.sleep(0.5)
        later = jammed_client()
        assert later is not None
        assert later["sent"] == sent  # it takes nothing more
        assert later["dropped"] > jammed["dropped"]
    finally:
        stalled.close()
    ks = [m["k"] for m in live]  # the live browser missed nothing meanwhile
    assert len(ks) >= 20
    assert all(b - a == 20 for a, b in itertools.pairwise(ks))


def test_shift_view_of_a_3_to_4_shift(bench: HmiBench) -> None:
    bench.request({"cmd": "set_param", "name": "gear", "value": "4"})
    try:
        assert wait_for(lambda: get(bench, "api/shift")[0] == 200, 10.0)
        shift = get(bench, "api/shift")[1]
    finally:
        bench.request({"cmd": "set_param", "name": "gear", "value": "3"})
    assert (shift["from"], shift["to"], shift["off"], shift["on"]) == ("3", "4", "K81", "K27")
    assert shift["t_ms"][0] == -200.0
    assert shift["dt_ms"] == 1.0
    t = shift["t_ms"]
    assert all(abs(b - a - 1.0) < 1e-6 for a, b in itertools.pairwise(t))
    p_off, p_on = shift["p"]["K81"], shift["p"]["K27"]
    assert p_off[0] > 10.0 > p_off[-1]
    assert p_on[0] < 1.0 < 10.0 < p_on[-1]
    assert shift["sync_ms"] is not None
    assert 0.0 < shift["sync_ms"] < t[-1]
    msgs = collect(bench, 0.5)  # a new browser gets the last shift at once
    assert any(m["type"] == "shift" and m["shift"]["t0_s"] == shift["t0_s"] for m in msgs)


def test_a_taken_port_stops_the_start_with_exit_2(tmp_path: Path) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "bench_server", "run", "--duration", "1", "--no-s7",
             "--no-doip", "--no-modbus", "--no-opcua", "--control", "tcp://127.0.0.1:*",
             "--telemetry", "tcp://127.0.0.1:*", "--socketcand-port", "0",
             "--hmi-port", str(port)],
            capture_output=True, text=True, timeout=60, cwd=tmp_path,
        )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert (
        f"hmi.port: the HMI cannot listen on 127.0.0.1:{port}: address already in use"
        in proc.stderr
    )
    assert "Traceback" not in proc.stderr


def test_without_the_control_socket_in_one_process(tmp_path: Path) -> None:
    """One loop: the HMI's requests through the control socket's inbox, and without it."""
    extra = '[runtime]\nprocesses = "single"\n'
    with hmi_bench(tmp_path, extra) as b:
        assert post(b, {"cmd": "pause"})[0] == 200
        assert b.status()["state"] == "paused"
    port = free_port()
    (tmp_path / "nocontrol.toml").write_text(
        "[control]\nenabled = false\n[telemetry]\nenabled = false\n[socketcand]\nport = 0\n"
        "[modbus]\nenabled = false\n[opcua]\nenabled = false\n[s7]\nenabled = false\n"
        f'[doip]\nenabled = false\n[runtime]\nprocesses = "single"\nduration_s = 6.0\n'
        f'[hmi]\nport = {port}\ntoken = "{b.token}"\n'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--config", str(tmp_path / "nocontrol.toml"),
         "--timing-log", str(tmp_path / "n.bstl")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}/"
    try:
        nb = HmiBench(proc, url, "", "")
        assert wait_for(lambda: _up(url), 30.0)
        status, reply = post(nb, {"cmd": "pause"})
        assert status == 200
        assert reply["result"]["state"] == "paused"
        assert asyncio.run(_get(url + "api/status"))[1]["state"] == "paused"
    finally:
        proc.wait(30)
    assert proc.returncode == 0


def _up(url: str) -> bool:
    try:
        return asyncio.run(_get(url + "api/info"))[0] == 200
    except aiohttp.ClientError:
        return False
