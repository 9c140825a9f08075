"""The socketcand bridge, driven by python-can's own socketcand client in another process."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


CLIENT = r"""
import json, sys, time, can, isotp, udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
port = int(sys.argv[1])
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0")
out = {"ids": []}
t_end = time.monotonic() + 0.5
while time.monotonic() < t_end:
    m = bus.recv(0.1)
    if m is not None:
        out["ids"].append(m.arbitration_id)
notifier = can.Notifier(bus, [])
addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9)
stack = isotp.NotifierBasedCanStack(bus, notifier, address=addr, params={"blocking_send": True})
cfg = dict(udsoncan.configs.default_client_config)
cfg["data_identifiers"] = {0xF190: udsoncan.AsciiCodec(17)}
cfg["p2_timeout"] = 2.0
with Client(PythonIsoTpConnection(stack), config=cfg) as client:
    out["vin"] = client.read_data_by_identifier(0xF190).service_data.values[0xF190]
notifier.stop()
bus.shutdown()
print(json.dumps(out))
"""


def start_server(tmp_path: Path, port: int) -> subprocess.Popen[str]:
    """``bench-server run`` with socketcand on ``port``; returns once the bridge listens."""
    server = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--timing-log", str(tmp_path / "t.bstl"),
         "--telemetry", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*",
         "--socketcand-port", str(port), "--modbus-port", "0", "--no-opcua"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert server.stderr is not None
    for _ in range(200):
        if "socketcand" in server.stderr.readline():
            break
    return server


def test_python_can_socketcand_client_reaches_the_bench(tmp_path: Path) -> None:
    port = free_port()
    server = start_server(tmp_path, port)
    try:
        client = subprocess.run(
            [sys.executable, "-c", CLIENT, str(port)], capture_output=True, text=True, timeout=60
        )
        assert client.returncode == 0, client.stderr
        out = json.loads(client.stdout)
        assert out["vin"] == "WDD2050001A000001"  # multi-frame UDS over TCP
        assert {0x181, 0x182, 0x183} <= set(out["ids"])  # the cyclic status frames
    finally:
        server.terminate()
        server.wait(30)
    assert server.returncode == 0


def test_malformed_commands_get_errors_and_the_connection_stays(tmp_path: Path) -> None:
    port = free_port()
    server = start_server(tmp_path, port)
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            assert s.recv(64) == b"< hi >"
            s.sendall(b"< open can9 >")
            assert s.recv(64).startswith(b"< error")
            s.sendall(b"< open vcan0 >")
            assert s.recv(64) == b"< ok >"
            s.sendall(b"< rawmode >")
            assert s.recv(64) == b"< ok >"
            s.sendall(b"< send 7E1 9 1 2 3 >< send zz 1 0 >< bogus >")
            time.sleep(0.3)
            data = s.recv(65536)
            assert data.count(b"< error") >= 3
            assert b"< frame 181 " in data  # still served
    finally:
        server.terminate()
        server.wait(30)
    assert server.returncode == 0


def test_no_frame_is_glued_to_the_rawmode_answer() -> None:
    """python-can's client reads the answer to ``< rawmode >`` with one recv and wants exactly
    ``< ok >``: with frames flooding the bus, none may arrive with it."""
    import asyncio
    import threading
    import uuid

    import can

    from bench_server.io.socketcand import RAW_DELAY_S, SocketcandServer

    channel = f"glue-{uuid.uuid4().hex}"
    stop = threading.Event()

    def flood() -> None:
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            while not stop.is_set():
                bus.send(can.Message(arbitration_id=0x181, data=b"\x01" * 8, is_extended_id=False))
                time.sleep(0.0002)
        finally:
            bus.shutdown()

    def client(port: int) -> tuple[bytes, bytes]:
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            assert s.recv(64) == b"< hi >"
            s.sendall(b"< open " + channel.encode() + b" >")
            assert s.recv(64) == b"< ok >"
            s.sendall(b"< rawmode >")
            time.sleep(RAW_DELAY_S / 2)  # a client slow to read, but within the delay
            answer = s.recv(256)
            time.sleep(0.3)
            return answer, s.recv(65536)

    async def scenario() -> tuple[bytes, bytes]:
        bridge = SocketcandServer("virtual", channel, "127.0.0.1", 0)
        await bridge.start()
        try:
            return await asyncio.to_thread(client, bridge.port)
        finally:
            await bridge.close()

    sender = threading.Thread(target=flood, daemon=True)
    sender.start()
    try:
        answer, later = asyncio.run(scenario())
    finally:
        stop.set()
        sender.join(5)
    assert answer == b"< ok >"
    assert later.startswith(b"< frame 181 ")  # and then the frames flow
