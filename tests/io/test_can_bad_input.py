"""Bad input on CAN: random frames and UDS payloads, malformed ISO-TP, a burst, a dead listener."""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from typing import TYPE_CHECKING

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench_server.app import run_server
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix
from bench_server.ecu.tcu import Tcu
from bench_server.ecu.uds.server import UdsServer
from bench_server.io.can_endpoint import CanEndpoint, CanKind
from bench_server.plant.kernel import FastBench
from bench_server.plant.ports import PlantInputs
from tests.helpers.bench import HandBench

if TYPE_CHECKING:
    from collections.abc import Callable

CFG = load_config()
PARAMS = load_bench_params(CFG)


def server_on(channel: str) -> tuple[HandBench, CanEndpoint, can.BusABC]:
    ep = CanEndpoint("virtual", channel)
    ep.start()
    srv = HandBench(CFG, PARAMS, FastBench(PARAMS), can=ep, matrix=build_matrix(CFG, PARAMS, None))
    tester = can.Bus(interface="virtual", channel=channel)
    return srv, ep, tester


def wait_until(pred: Callable[[], bool], timeout_s: float = 30.0) -> None:
    """Poll ``pred`` until it holds; fail after ``timeout_s`` (a deadline, not a threshold)."""
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"condition not met within {timeout_s} s")
        time.sleep(0.0005)


def send_all(ep: CanEndpoint, tester: can.BusABC, frames: list[can.Message]) -> None:
    """Send ``frames`` and wait until the endpoint's notifier thread has queued every one."""
    want = ep.counters.rx + len(frames)
    for m in frames:
        tester.send(m)
    wait_until(lambda: ep.counters.rx >= want)


def run_cycles(srv: HandBench, n: int, start: int = 0) -> None:
    for k in range(start, start + n):
        srv.cycle(k)


def ask_tester_present(
    srv: HandBench, ep: CanEndpoint, tester: can.BusABC, k0: int
) -> bytes | None:
    """Tester present; the answer within 50 cycles (the virtual bus delivers a send at once)."""
    req = can.Message(
        arbitration_id=0x7E1, data=b"\x02\x3e\x00\x00\x00\x00\x00\x00", is_extended_id=False
    )
    send_all(ep, tester, [req])
    for k in range(k0, k0 + 50):
        srv.cycle(k)
        while (msg := tester.recv(0.0)) is not None:
            if msg.arbitration_id == 0x7E9:
                return bytes(msg.data)
    return None


frames = st.lists(
    st.tuples(
        st.sampled_from([0x7E1, 0x201, 0x202, 0x181, 0x123, 0x7DF]) | st.integers(0, 0x7FF),
        st.binary(min_size=0, max_size=8),
    ),
    max_size=40,
)


_SHARED: dict[str, object] = {}


def shared() -> tuple[HandBench, CanEndpoint, can.BusABC]:
    """One server for all examples: state carried between examples is more adversarial."""
    if not _SHARED:
        srv, ep, tester = server_on(f"fuzz-{uuid.uuid4().hex}")
        _SHARED.update(srv=srv, ep=ep, tester=tester, k=0)
    return _SHARED["srv"], _SHARED["ep"], _SHARED["tester"]  # type: ignore[return-value]


@settings(max_examples=60, deadline=None)
@given(batch=frames)
def test_random_frames_never_escape_and_uds_keeps_answering(batch: list[tuple[int, bytes]]) -> None:
    srv, ep, tester = shared()
    k = int(_SHARED["k"])  # type: ignore[call-overload]
    send_all(
        ep, tester, [can.Message(arbitration_id=f, data=d, is_extended_id=False) for f, d in batch]
    )
    run_cycles(srv, 10, k)
    assert srv.can is not None
    assert srv.can.isotp is not None
    srv.can.isotp.layer.reset()  # a random first frame may have opened a long reception
    while tester.recv(0.0) is not None:
        pass
    reply = ask_tester_present(srv, ep, tester, k + 10)
    _SHARED["k"] = k + 60
    assert reply is not None
    assert reply[:3] in (b"\x02\x7e\x00", b"\x03\x7f\x3e")  # answered (0x22 while a routine runs)


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=0, max_size=64), session=st.sampled_from([0x01, 0x03]))
def test_random_uds_payloads_get_a_well_formed_answer(payload: bytes, session: int) -> None:
    srv, _ep, _tester = shared()
    uds = UdsServer(Tcu(srv.station.tcu.p))
    uds.request(bytes((0x10, session)), 0.0)
    out = uds.request(payload, 0.0)
    assert len(out) <= 1
    if out:
        r = out[0]
        assert r[0] == 0x7F or r[0] == payload[0] + 0x40
        if r[0] == 0x7F:
            assert len(r) == 3
            assert r[1] == payload[0]
    assert uds.request(b"\x3e\x00", 0.0) in ([b"\x7e\x00"], [b"\x7f\x3e\x22"])


@pytest.mark.parametrize(
    "data",
    [
        b"\x21\x01\x02\x03\x04\x05\x06\x07",  # consecutive frame without a first frame
        b"\x10\x00\x22\xf1\x90\x00\x00\x00",  # first frame announcing length 0
        b"\x30\x00\x00\x00\x00\x00\x00\x00",  # a flow control nobody asked for
        b"\xf5\x01",  # PCI type 0xF
        b"",  # empty frame
        b"\x09\x22\xf1\x90",  # single frame longer than its data
    ],
)
def test_malformed_isotp_is_ignored(data: bytes) -> None:
    srv, ep, tester = server_on(f"isotp-{uuid.uuid4().hex}")
    try:
        send_all(ep, tester, [can.Message(arbitration_id=0x7E1, data=data, is_extended_id=False)])
        run_cycles(srv, 10)
        assert srv.can is not None
        assert srv.can.isotp is not None
        srv.can.isotp.layer.reset()
        assert ask_tester_present(srv, ep, tester, 10) is not None
    finally:
        tester.shutdown()
        ep.close()


def test_a_failing_listener_stops_the_server(tmp_path) -> None:
    channel = f"dead-{uuid.uuid4().hex}"
    off = {"telemetry.enabled": (False, "t"), "control.enabled": (False, "t"),
           "modbus.port": (0, "t"), "opcua.enabled": (False, "t"),
           "runtime.processes": ("single", "t")}  # fmt: skip
    cfg = load_config(
        None, {"can.channel": (channel, "t"), "socketcand.enabled": (False, "t"), **off}
    )

    class Dying(FastBench):
        def step(self, inputs):
            out = super().step(inputs)
            if out.t_s > 0.2:
                ep = track["server_ep"]
                ep._notifier.listeners[0].on_error(OSError(100, "Network is down"))
            return out

    track: dict = {}
    orig = CanKind.attach

    def spy(self: CanKind, bus: CanEndpoint) -> None:
        orig(self, bus)
        track["server_ep"] = bus

    CanKind.attach = spy  # type: ignore[method-assign]
    try:
        result = run_server(cfg, PARAMS, str(tmp_path / "t.bstl"), 5.0, plant=Dying(PARAMS))
    finally:
        CanKind.attach = orig  # type: ignore[method-assign]
    assert result.exit_code == 1
    assert "Network is down" in (result.error or "")
    clock = FastBench(PARAMS)  # the cycle whose plant step first passes 0.2 s, then one more
    n_dying = next(n for n in range(1, 10_000) if clock.step(PlantInputs((0.0,) * 6)).t_s > 0.2)
    assert result.summary["cycles"] == n_dying + 1  # stopped by the very next cycle


def test_burst_of_10000_frames_per_second(tmp_path) -> None:
    channel = f"burst-{uuid.uuid4().hex}"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    control = f"tcp://127.0.0.1:{port}"
    cfg = load_config(None, {"can.channel": (channel, "t"), "telemetry.enabled": (False, "t"),
                             "control.endpoint": (control, "t"), "socketcand.enabled": (False, "t"),
                             "can.rx_queue_frames": (64, "t"), "modbus.port": (0, "t"),
                             "opcua.enabled": (False, "t"),
                             # the tester's virtual bus is in this process: so is the server's
                             "runtime.processes": ("single", "t")})  # fmt: skip
    status: dict = {}
    during: list[int] = []  # executed cycles before, during and at the end of the burst

    def flood() -> None:
        import zmq

        req = zmq.Context.instance().socket(zmq.REQ)
        req.setsockopt(zmq.LINGER, 0)
        req.setsockopt(zmq.RCVTIMEO, 30_000)  # a deadline: the server answers between cycles
        req.connect(control)  # ZeroMQ holds the request until the server has bound

        def ask(cmd: str = "status") -> dict:
            req.send_json({"cmd": cmd})
            return req.recv_json()["result"]

        bus = can.Bus(interface="virtual", channel=channel)
        try:
            end = time.monotonic() + 30.0
            while ask()["executed_cycles"] == 0 and time.monotonic() < end:
                time.sleep(0.01)  # until the cycle runs (its CAN endpoint opened before)
            during.append(ask()["executed_cycles"])
            t0 = time.monotonic()
            for i in range(10_000):
                bus.send(
                    can.Message(
                        arbitration_id=0x123, data=i.to_bytes(4, "big"), is_extended_id=False
                    )
                )
                if i % 100 == 99:  # the load: 100 frames every 10 ms, 10 000 frames in 1 s
                    time.sleep(max(0.0, t0 + (i + 1) / 10_000 - time.monotonic()))
                if i % 2000 == 1999:
                    during.append(ask()["executed_cycles"])
            end = time.monotonic() + 30.0  # until every frame is received and handled
            while time.monotonic() < end:
                status.update(ask())
                c = status["can"]
                if c["rx"] >= 10_000 and c["unknown_frames"] + c["rx_overflow"] >= 10_000:
                    break
                time.sleep(0.01)
        finally:
            bus.shutdown()
            ask("stop")
            req.close(0)

    t = threading.Thread(target=flood)
    t.start()
    result = run_server(cfg, PARAMS, str(tmp_path / "t.bstl"), 120.0)
    t.join(30)
    assert result.exit_code == 0, result.error
    can_st = status["can"]
    assert can_st["rx"] == 10_000  # every frame reached the endpoint
    assert can_st["unknown_frames"] + can_st["rx_overflow"] == 10_000  # handled or dropped, counted
    # the cycle kept running through the burst (and after it: it drained every frame)
    looks = [*during, status["executed_cycles"]]
    assert len(looks) == 7
    assert all(a <= b for a, b in itertools.pairwise(looks)), looks
    assert looks[0] < looks[3] < looks[5], looks  # before, half-way, at the last frame


def teardown_module() -> None:
    if _SHARED:
        _SHARED["tester"].shutdown()  # type: ignore[attr-defined]
        _SHARED["ep"].close()  # type: ignore[attr-defined]
        _SHARED.clear()
