"""UDS routine 0x0203 (park lock test), exact bytes, with hand-made plant values."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from bench_server.plant.ports import PlantOutputs
from tests.ecu.conftest import unlock

if TYPE_CHECKING:
    from bench_server.ecu.tcu import Tcu
    from bench_server.ecu.uds.server import UdsServer

PENDING = b"\x7f\x31\x78"
P_200MS = b"\x31\x01\x02\x03\x01\x00\xc8"  # start 0x0203: P, timeout 200 ms
NOT_P_200MS = b"\x31\x01\x02\x03\x00\x00\xc8"


def parked(tcu: Tcu, state: str = "out", ratchets: int = 0, torque: float = 0.0) -> PlantOutputs:
    n = len(tcu.p.elements)
    base = PlantOutputs(0.0, (0.0,) * 8, 0.0, 0.0, 0.0, 0.0, (0.0,) * n, ("S1",) * n,
                        (0.0,) * n, (0.0,) * n, 0.0, 0.0)  # fmt: skip
    return replace(base, park_state=state, park_engaged=state == "engaged",
                   park_ratchet_count=ratchets, park_torque_nm=torque)  # fmt: skip


def test_park_routine_needs_a_session_and_the_unlock(uds: UdsServer) -> None:
    assert uds.request(P_200MS, 0.0) == [b"\x7f\x31\x7f"]  # default session
    assert uds.request(b"\x10\x03", 0.0) == [b"\x50\x03\x00\x32\x01\xf4"]
    assert uds.request(P_200MS, 0.0) == [b"\x7f\x31\x33"]  # locked


def test_park_routine_commands_p_and_reports_engaged_and_ratchets(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds, now=1.0)
    assert not tcu.park_request()
    assert uds.request(P_200MS, 1.0) == [PENDING]
    assert tcu.park_request()  # the routine commands P
    assert uds.poll(1.001, parked(tcu, "tip", ratchets=5)) == []
    assert uds.poll(1.02, parked(tcu, "drop", ratchets=6)) == []
    out = uds.poll(1.05, parked(tcu, "engaged", ratchets=7, torque=-321.4))
    # status 0, engaged 1, state 3, 2 ratchets during the routine, 50 ms, torque -321 N*m
    assert out == [b"\x71\x01\x02\x03" + b"\x00\x01\x03" + b"\x00\x02" + b"\x00\x32" + b"\xfe\xbf"]
    assert uds.request(b"\x31\x03\x02\x03", 1.1) == [b"\x71\x03\x02\x03" + out[0][4:]]
    assert tcu.park_request()  # P stays commanded until the session ends
    uds.request(b"\x10\x01", 1.2)
    assert not tcu.park_request()


def test_release_under_too_much_load_times_out_engaged(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds, now=0.0)
    assert uds.request(NOT_P_200MS, 0.0) == [PENDING]
    assert uds.poll(0.001, parked(tcu, "engaged", torque=-1100.0)) == []
    assert uds.poll(0.1, parked(tcu, "engaged", torque=-1100.0)) == []  # still held
    out = uds.poll(0.2, parked(tcu, "engaged", torque=-1100.0))
    assert out == [b"\x71\x01\x02\x03" + b"\x01\x01\x03" + b"\x00\x00" + b"\x00\xc8" + b"\xfb\xb4"]


def test_park_routine_option_errors(uds: UdsServer) -> None:
    unlock(uds, now=0.0)
    assert uds.request(b"\x31\x01\x02\x03\x01\x00", 0.0) == [b"\x7f\x31\x13"]  # 2 bytes
    assert uds.request(b"\x31\x01\x02\x03\x02\x00\xc8", 0.0) == [b"\x7f\x31\x31"]  # not 0/1
    assert uds.request(b"\x31\x01\x02\x03\x01\x00\x00", 0.0) == [b"\x7f\x31\x31"]  # 0 ms
    assert uds.request(b"\x31\x01\x02\x03\x01\x27\x11", 0.0) == [b"\x7f\x31\x31"]  # 10001 ms
    assert uds.request(b"\x31\x03\x02\x03", 0.0) == [b"\x7f\x31\x24"]  # no result yet
