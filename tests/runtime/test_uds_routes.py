"""The station's one UDS server and its channels: a routine's own answers go to who started it."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import station_parts
from bench_server.plant.kernel import FastBench
from bench_server.station import Station
from tests.helpers import scopes

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams

MASK = 0x5A3C96E1
SHIFT = b"\x31\x01\x02\x01\x03\x04\x00\xfa"  # the overlap shift 3 -> 4, tau 250 ms


@pytest.fixture(scope=scopes.session)
def params() -> BenchParams:
    return load_bench_params(load_config())


@pytest.fixture
def station(params: BenchParams) -> Station:
    return Station(station_parts(load_config(), params, FastBench(params), None, None, False))


def unlock(st: Station, channel: str) -> None:
    for k in range(-1000, 0):  # 1 s of running in 3rd gear first (the routine's conditions)
        st.cycle(k)
    assert st.uds_request(b"\x10\x03", channel)[0][:2] == b"\x50\x03"
    seed = st.uds_request(b"\x27\x01", channel)[0][2:6]
    key = (int.from_bytes(seed, "big") ^ MASK).to_bytes(4, "big")
    assert st.uds_request(b"\x27\x02" + key, channel) == [b"\x67\x02"]


def run_until_done(st: Station, k0: int, cycles: int = 5000) -> int:
    for k in range(k0, k0 + cycles):
        st.cycle(k)
        if st.uds.routine is None:
            return k + 1
    raise AssertionError("the routine did not end")


def test_a_routine_started_over_doip_answers_only_there(station: Station) -> None:
    st = station
    unlock(st, "doip:7")  # one session and security state, whichever channel
    assert st.uds_request(SHIFT, "doip:7") == [b"\x7f\x31\x78"]  # immediate: to the caller
    st.cycle(0)
    assert st.uds_request(b"\x3e\x00") == [b"\x7e\x00"]  # CAN's TesterPresent: CAN's answer
    assert st.uds_request(b"\x22\xf1\x90", "doip:8") == [b"\x7f\x22\x22"]  # busy
    run_until_done(st, 1)
    assert list(st.uds_out) == []  # nothing onto CAN
    routed = list(st.uds_routed)
    assert [ch for ch, _ in routed] == ["doip:7"] * len(routed)
    assert routed[-1][1][:4] == b"\x71\x01\x02\x01"


def test_a_routine_started_over_can_answers_on_can(station: Station) -> None:
    st = station
    unlock(st, "doip:7")
    assert st.uds_request(SHIFT) == [b"\x7f\x31\x78"]  # from CAN (the default channel)
    st.cycle(0)
    assert st.uds_request(b"\x3e\x00", "doip:7") == [b"\x7e\x00"]  # does not take it over
    run_until_done(st, 1)
    assert list(st.uds_routed) == []
    assert list(st.uds_out)[-1][:4] == b"\x71\x01\x02\x01"
