"""ZeroMQ endpoints on loopback: control replies (also to garbage), non-blocking telemetry."""

from __future__ import annotations

import asyncio
import json

import pytest
import zmq
import zmq.asyncio

from bench_server.io.control import ControlServer, Request, SetParam, parse_request
from bench_server.io.telemetry import Publisher


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"\xff\xfe", "not a JSON request"),
        (b"{nope", "not a JSON request"),
        (b"[]", "request"),
        (b'{"cmd": "explode"}', "cmd"),
        (b'{"cmd": "set_param", "name": "x"}', "value"),
        (b'{"cmd": "status", "extra": 1}', "extra"),
    ],
)
def test_parse_refuses_garbage(raw: bytes, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        parse_request(raw)


def test_parse_valid() -> None:
    req = parse_request(b'{"cmd": "set_param", "name": "input_torque_nm", "value": 80}')
    assert isinstance(req, SetParam)
    assert req.value == 80


def test_control_server_answers_garbage_and_keeps_serving() -> None:
    async def scenario() -> list[dict]:
        seen: list[Request] = []

        async def handler(req: Request) -> dict:
            seen.append(req)
            if isinstance(req, SetParam) and req.name == "bad":
                raise ValueError("unknown parameter 'bad'")
            return {"cmd": req.cmd}

        server = ControlServer("tcp://127.0.0.1:*", handler)
        task = asyncio.create_task(server.serve())
        ctx = zmq.asyncio.Context.instance()
        client = ctx.socket(zmq.REQ)
        client.setsockopt(zmq.LINGER, 0)
        client.connect(server.endpoint)
        replies = []
        for raw in [
            b"garbage",
            b'{"cmd": "set_param", "name": "bad", "value": 1}',
            b'{"cmd": "pause"}',
            bytes(range(256)),
            b'{"cmd": "status"}',
        ]:
            await client.send(raw)
            replies.append(json.loads(await asyncio.wait_for(client.recv(), 5)))
        client.close(0)
        task.cancel()
        server.close()
        assert [r.cmd for r in seen] == ["set_param", "pause", "status"]
        return replies

    replies = asyncio.run(scenario())
    assert [r["ok"] for r in replies] == [False, False, True, False, True]
    assert "not a JSON request" in replies[0]["error"]
    assert "unknown parameter" in replies[1]["error"]
    assert replies[2]["result"] == {"cmd": "pause"}


def test_slow_subscriber_never_blocks_and_drops_are_counted() -> None:
    pub = Publisher("tcp://127.0.0.1:*", sndhwm=5)
    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVHWM, 5)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(pub.endpoint)
    # wait until the subscription has reached the publisher
    for _ in range(200):
        pub.publish(b"plant", {"probe": True})
        if sub.poll(10):
            break
    big = {"data": list(range(20_000))}  # ~100 kB a message: fills the socket buffers quickly
    results = [pub.publish(b"plant", big) for _ in range(2000)]
    assert not all(results)
    assert pub.drops == results.count(False) > 0
    assert pub.sent >= results.count(True)
    sub.close(0)
    pub.close()


def test_no_subscriber_is_fine() -> None:
    pub = Publisher("tcp://127.0.0.1:*")
    assert all(pub.publish(b"timing", {"i": i}) for i in range(1000))
    assert pub.drops == 0
    pub.close()


def test_busy_address_raises() -> None:
    first = Publisher("tcp://127.0.0.1:*")
    with pytest.raises(zmq.ZMQError):
        Publisher(first.endpoint)
    first.close()
