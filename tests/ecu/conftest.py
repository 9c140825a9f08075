from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.ecu.tcu import Tcu, TcuParams
from bench_server.ecu.uds.server import UdsServer
from tests.helpers import scopes

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams


@pytest.fixture(scope=scopes.session)
def bench_params() -> BenchParams:
    return load_bench_params(load_config())


@pytest.fixture
def tcu(bench_params: BenchParams) -> Tcu:
    tr = bench_params.train
    return Tcu(
        TcuParams(
            elements=tr.element_names,
            gears={g: v.elements for g, v in tr.gears.items()},
            ratios={g: float(v.ratio) for g, v in tr.gears.items()},
        )
    )


@pytest.fixture
def uds(tcu: Tcu) -> UdsServer:
    return UdsServer(tcu)


def unlock(uds: UdsServer, session: int = 0x03, now: float = 0.0) -> None:
    assert (
        uds.request(bytes((0x10, session)) if session != 0x40 else b"\x10\x03", now)[0][0] == 0x50
    )
    if session == 0x40:
        assert uds.request(b"\x10\x40", now)[0][:2] == b"\x50\x40"
    seed = uds.request(b"\x27\x01", now)[0][2:6]
    key = (int.from_bytes(seed, "big") ^ uds.p.key_mask).to_bytes(4, "big")
    assert uds.request(b"\x27\x02" + key, now) == [b"\x67\x02"]


#: the five states the server can be in: name -> (session, unlocked); the default session is
#: always locked (the unlock needs a non-default session, and every session change relocks)
STATES = {
    "default": (0x01, False),
    "extended-locked": (0x03, False),
    "extended-unlocked": (0x03, True),
    "eol-locked": (0x40, False),
    "eol-unlocked": (0x40, True),
}


def enter(uds: UdsServer, state: str) -> None:
    """Bring the server into one of :data:`STATES`."""
    session, unlocked = STATES[state]
    if unlocked:
        unlock(uds, session)
        return
    if session != 0x01:
        assert uds.request(b"\x10\x03", 0.0)[0][:2] == b"\x50\x03"
    if session == 0x40:
        assert uds.request(b"\x10\x40", 0.0)[0][:2] == b"\x50\x40"
    assert (uds.session, uds.unlocked) == (session, False)
