"""UDS data services in exact bytes: DID encodings (0x22), writes (0x2E), IO control (0x2F),
resets (0x11), DTC reports (0x19, 0x14), tester present (0x3E) and the S3 timeout.

Encodings from README "UDS": 0101 speeds as 2 x int32 mrad/s, 0102 pressures as 6 x uint16
mbar, 0103 actuator states (S1-S4 = 1-4), 0104 the gear as ASCII; 0x2F 03 takes uint16 mbar;
DTCs are 3-byte codes with the ISO 14229-1 status byte (availability mask 0x7F).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.ecu.dtc import Dtc
from bench_server.ecu.tcu import TcuCommand
from bench_server.plant.ports import PlantOutputs
from tests.ecu.conftest import unlock

if TYPE_CHECKING:
    from bench_server.ecu.tcu import Tcu
    from bench_server.ecu.uds.server import UdsServer

# the DTC codes as the README and the DBC's diagnostics spell them
C10087, P073000, P084000 = b"\xc1\x00\x87", b"\x07\x30\x00", b"\x08\x40\x00"


def one(uds: UdsServer, req: bytes, now: float = 0.0) -> bytes:
    out = uds.request(req, now)
    assert len(out) == 1
    return out[0]


def outputs(tcu: Tcu, w_in: float, w_out: float, pressures: tuple[float, ...],
            states: tuple[str, ...]) -> PlantOutputs:  # fmt: skip
    n = len(tcu.p.elements)
    return PlantOutputs(0.0, (0.0,) * 8, w_in, w_out, 0.0, 0.0, pressures, states,
                        (0.0,) * n, (0.0,) * n, 0.0, 0.0)  # fmt: skip


def gear_cmd(tcu: Tcu, gear: str, bar: float = 12.0) -> TcuCommand:
    els = tcu.p.gears[gear]
    return TcuCommand(tuple(bar if n in els else 0.0 for n in tcu.p.elements))


def mrad(w: float) -> bytes:
    return round(w * 1000).to_bytes(4, "big", signed=True)


# -- 0x22 -----------------------------------------------------------------------------
def test_measurement_dids_before_any_plant_value(uds: UdsServer, tcu: Tcu) -> None:
    n = len(tcu.p.elements)
    assert one(uds, b"\x22\x01\x01") == b"\x62\x01\x01" + bytes(8)
    assert one(uds, b"\x22\x01\x02") == b"\x62\x01\x02" + bytes(2 * n)
    assert one(uds, b"\x22\x01\x03") == b"\x62\x01\x03" + b"\x01" * n  # all S1
    assert one(uds, b"\x22\x01\x04") == b"\x62\x01\x04?"  # gear unknown


def test_measurement_dids_encode_the_plant_values(uds: UdsServer, tcu: Tcu) -> None:
    w_out = -12.3456  # reverse: both speeds signed
    w_in = w_out * tcu.p.ratios["R"]
    pressures = (0.0, 1.234, 12.0, 65.535, 70.0, 0.0005)
    states = ("S4", "S3", "S2", "S1", "S2", "S3")
    tcu.step(0.0, gear_cmd(tcu, "R"), outputs(tcu, w_in, w_out, pressures, states))
    assert tcu.gear == "R"
    # -12.3456 rad/s = -12346 mrad/s = 0xFFFFCFC6 (two's complement)
    assert one(uds, b"\x22\x01\x01") == b"\x62\x01\x01" + mrad(w_in) + b"\xff\xff\xcf\xc6"
    mbar = (0, 1234, 12000, 65535, 65535, 0)  # 70 bar clamps to the uint16 maximum
    assert one(uds, b"\x22\x01\x02") == b"\x62\x01\x02" + b"".join(
        v.to_bytes(2, "big") for v in mbar
    )
    assert one(uds, b"\x22\x01\x03") == b"\x62\x01\x03\x04\x03\x02\x01\x02\x03"
    assert one(uds, b"\x22\x01\x04") == b"\x62\x01\x04R"


def test_several_dids_in_one_request_and_their_length_rules(uds: UdsServer, tcu: Tcu) -> None:
    w_out = 100.0
    w_in = w_out * tcu.p.ratios["3"]
    n = len(tcu.p.elements)
    tcu.step(0.0, gear_cmd(tcu, "3"), outputs(tcu, w_in, w_out, (0.0,) * n, ("S1",) * n))
    assert one(uds, b"\x22\x01\x04\x01\x01") == (
        b"\x62\x01\x04" + b"3" + b"\x01\x01" + mrad(w_in) + mrad(w_out)
    )
    assert one(uds, b"\x22\x01\x04\x12\x34") == b"\x7f\x22\x31"  # one unknown DID: refused
    assert one(uds, b"\x22\x01\x04\x01") == b"\x7f\x22\x13"  # half a DID
    assert one(uds, b"\x22") == b"\x7f\x22\x13"


# -- 0x2E -----------------------------------------------------------------------------
def test_write_serial_limits(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds, 0x40)
    vin = tcu.vin
    assert one(uds, b"\x2e\xf1\x8c" + b"A") == b"\x6e\xf1\x8c"  # one character is enough
    assert tcu.serial == "A"
    assert tcu.vin == vin
    assert one(uds, b"\x22\xf1\x8c") == b"\x62\xf1\x8cA"
    longest = bytes(range(0x20, 0x20 + 31)) + b"\x7e"  # 32 printable characters, both ends
    assert one(uds, b"\x2e\xf1\x8c" + longest) == b"\x6e\xf1\x8c"
    assert tcu.serial == longest.decode("ascii")
    assert one(uds, b"\x2e\xf1\x8c" + b"B" * 33) == b"\x7f\x2e\x31"  # too long
    assert one(uds, b"\x2e\xf1\x8c" + b"AB\x7f") == b"\x7f\x2e\x31"  # DEL is not printable
    assert one(uds, b"\x2e\xf1\x8c" + b"AB\x1f") == b"\x7f\x2e\x31"
    assert one(uds, b"\x2e\xf1\x8c") == b"\x7f\x2e\x13"  # no data
    assert tcu.serial == longest.decode("ascii")  # the refusals changed nothing


def test_write_vin_is_exactly_17_characters(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds, 0x40)
    serial = tcu.serial
    assert one(uds, b"\x2e\xf1\x90" + b"V" * 16) == b"\x7f\x2e\x13"
    assert one(uds, b"\x2e\xf1\x90" + b"V" * 18) == b"\x7f\x2e\x13"
    assert one(uds, b"\x2e\xf1\x90" + b"V" * 16 + b"\x19") == b"\x7f\x2e\x31"
    assert tcu.vin == tcu.p.vin
    assert one(uds, b"\x2e\xf1\x90" + b"V" * 17) == b"\x6e\xf1\x90"
    assert tcu.vin == "V" * 17
    assert tcu.serial == serial
    assert one(uds, b"\x22\xf1\x90") == b"\x62\xf1\x90" + b"V" * 17


# -- 0x2F -----------------------------------------------------------------------------
def io(k: int) -> bytes:
    return (0x0201 + k).to_bytes(2, "big")


def test_io_control_addresses_every_element_and_no_other(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds)
    n = len(tcu.p.elements)
    for k in (0, n - 1):
        assert one(uds, b"\x2f" + io(k) + b"\x03\x05\xdc") == b"\x6f" + io(k) + b"\x03\x05\xdc"
        assert tcu.overrides[tcu.p.elements[k]] == 1.5
    assert one(uds, b"\x2f\x02\x00\x03\x05\xdc") == b"\x7f\x2f\x31"  # below 0x0201
    assert one(uds, b"\x2f" + io(n) + b"\x03\x05\xdc") == b"\x7f\x2f\x31"  # one past the last
    assert set(tcu.overrides) == {tcu.p.elements[0], tcu.p.elements[n - 1]}


def test_io_control_pressure_limit_and_lengths(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds)
    top = round(tcu.p.max_pressure_command_bar * 1000)
    k = 2
    assert one(uds, b"\x2f" + io(k) + b"\x03" + top.to_bytes(2, "big")) == (
        b"\x6f" + io(k) + b"\x03" + top.to_bytes(2, "big")
    )
    assert tcu.overrides == {tcu.p.elements[k]: tcu.p.max_pressure_command_bar}
    assert one(uds, b"\x2f" + io(k) + b"\x03" + (top + 1).to_bytes(2, "big")) == b"\x7f\x2f\x31"
    assert one(uds, b"\x2f" + io(k) + b"\x03\x01") == b"\x7f\x2f\x13"
    assert one(uds, b"\x2f" + io(k) + b"\x03\x01\x02\x03") == b"\x7f\x2f\x13"
    assert one(uds, b"\x2f" + io(k) + b"\x00\x00") == b"\x7f\x2f\x13"
    assert one(uds, b"\x2f" + io(k)) == b"\x7f\x2f\x13"
    assert tcu.overrides == {tcu.p.elements[k]: tcu.p.max_pressure_command_bar}


def test_io_control_answers_the_effective_command(uds: UdsServer, tcu: Tcu) -> None:
    """The response carries the element's command after the request: the override, or the
    automation's command once control is returned; the valve follows it."""
    unlock(uds)
    cmd = gear_cmd(tcu, "3", bar=12.0)
    tcu.step(0.0, cmd, None)
    k = tcu.p.elements.index("K81")  # in 3rd gear
    # returning control of an element that was never overridden: nothing to undo, answered
    assert one(uds, b"\x2f" + io(k) + b"\x00") == b"\x6f" + io(k) + b"\x00\x2e\xe0"
    assert one(uds, b"\x2f" + io(k) + b"\x03\x0b\xb8") == b"\x6f" + io(k) + b"\x03\x0b\xb8"
    valves, _ = tcu.step(0.001, cmd, None)
    assert valves[k] == tcu.current_ma(3.0)
    assert one(uds, b"\x2f" + io(k) + b"\x00") == b"\x6f" + io(k) + b"\x00\x2e\xe0"  # 12 bar
    valves, _ = tcu.step(0.002, cmd, None)
    assert valves[k] == tcu.current_ma(12.0)


# -- 0x11, 0x3E, S3 -------------------------------------------------------------------
@pytest.mark.parametrize(("request_", "answer"), [(b"\x11\x03", [b"\x51\x03"]),
                                                   (b"\x11\x81", [])])  # fmt: skip
def test_ecu_reset_returns_to_default_and_hands_back_io(
    uds: UdsServer, tcu: Tcu, request_: bytes, answer: list[bytes]
) -> None:
    unlock(uds)
    one(uds, b"\x2f" + io(0) + b"\x03\x05\xdc")
    assert uds.request(request_, 1.0) == answer
    assert (uds.session, uds.unlocked, tcu.overrides, uds.resets) == (0x01, False, {}, 1)
    assert one(uds, b"\x11\x00") == b"\x7f\x11\x12"
    assert uds.resets == 1
    assert one(uds, b"\x11\x01") == b"\x51\x01"
    assert uds.resets == 2


def test_tester_present_keeps_the_session_and_io_control(uds: UdsServer, tcu: Tcu) -> None:
    s3 = uds.p.s3_timeout_s
    unlock(uds, now=0.0)
    one(uds, b"\x2f" + io(0) + b"\x03\x05\xdc")
    t = 0.0
    for _ in range(3):  # each request within S3 of the last one; without them S3 would expire
        t += 0.8 * s3
        assert uds.poll(t, None) == []
        assert uds.request(b"\x3e\x80", t) == []  # suppressed, but it still counts
    uds.poll(t + 0.99 * s3, None)
    assert (uds.session, uds.unlocked) == (0x03, True)
    assert tcu.overrides == {tcu.p.elements[0]: 1.5}
    uds.poll(t + 1.01 * s3, None)  # S3 expired: default session, relocked, IO back
    assert (uds.session, uds.unlocked, tcu.overrides) == (0x01, False, {})
    assert one(uds, b"\x3e\x81") == b"\x7f\x3e\x12"
    assert one(uds, b"\x3e\x00\x00") == b"\x7f\x3e\x13"


def test_default_session_request_hands_back_io_and_relocks(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds)
    one(uds, b"\x2f" + io(1) + b"\x03\x05\xdc")
    assert one(uds, b"\x10\x01") == b"\x50\x01\x00\x32\x01\xf4"
    assert (uds.session, uds.unlocked, tcu.overrides) == (0x01, False, {})
    assert uds.poll(100.0, None) == []  # nothing running, nothing to time out
    assert uds.session == 0x01


# -- 0x19, 0x14 -----------------------------------------------------------------------
def test_dtc_reports_by_status_mask(uds: UdsServer, tcu: Tcu) -> None:
    cleared = b"\x50"  # testNotCompletedSinceLastClear | testNotCompletedThisOperationCycle
    assert one(uds, b"\x19\x02\xff") == (
        b"\x59\x02\x7f" + C10087 + cleared + P073000 + cleared + P084000 + cleared
    )
    assert one(uds, b"\x19\x01\xff") == b"\x59\x01\x7f\x01\x00\x03"
    assert one(uds, b"\x19\x02\x01") == b"\x59\x02\x7f"  # nothing failed
    tcu.dtcs.report(Dtc.PRESSURE_OUT_OF_RANGE, True)  # failed now: 0x2F
    tcu.dtcs.report(Dtc.RATIO_IMPLAUSIBLE, True)
    tcu.dtcs.report(Dtc.RATIO_IMPLAUSIBLE, False)  # passed again, still confirmed: 0x2E
    assert one(uds, b"\x19\x02\x01") == b"\x59\x02\x7f" + P084000 + b"\x2f"
    assert one(uds, b"\x19\x02\x08") == b"\x59\x02\x7f" + P073000 + b"\x2e" + P084000 + b"\x2f"
    assert one(uds, b"\x19\x01\x08") == b"\x59\x01\x7f\x01\x00\x02"
    assert one(uds, b"\x19\x01\x40") == b"\x59\x01\x7f\x01\x00\x01"  # C10087 not yet tested
    tcu.dtcs.status[Dtc.COMMAND_TIMEOUT] = 0x80  # warning lamp: not supported by this ECU
    assert one(uds, b"\x19\x02\x80") == b"\x59\x02\x7f"
    assert one(uds, b"\x19\x03") == b"\x7f\x19\x12"  # sub-function before length
    assert one(uds, b"\x19\x02\x08\x00") == b"\x7f\x19\x13"
    assert one(uds, b"\x19\x01") == b"\x7f\x19\x13"


def test_clear_dtcs(uds: UdsServer, tcu: Tcu) -> None:
    for d in Dtc:
        tcu.dtcs.report(d, True)
    assert one(uds, b"\x14\xff\xff\xfe") == b"\x7f\x14\x31"
    assert one(uds, b"\x14\xff\xff\xff\x00") == b"\x7f\x14\x13"
    assert one(uds, b"\x19\x01\x08") == b"\x59\x01\x7f\x01\x00\x03"  # refusals cleared nothing
    assert one(uds, b"\x14\xff\xff\xff") == b"\x54"
    assert tcu.dtcs.status == dict.fromkeys(Dtc, 0x50)


# -- 0x27, 0x31 sub-functions -----------------------------------------------------------
def test_security_seeds_change_and_the_lockout_ends_after_10_s(uds: UdsServer) -> None:
    one(uds, b"\x10\x03")
    assert one(uds, b"\x27") == b"\x7f\x27\x13"  # no sub-function
    seeds = []
    for _ in range(uds.p.max_attempts):
        seed = one(uds, b"\x27\x01", 1.0)[2:]
        seeds.append(seed)
        wrong = (int.from_bytes(seed, "big") ^ uds.p.key_mask ^ 0x100).to_bytes(4, "big")
        one(uds, b"\x27\x02" + wrong, 1.0)
    assert len(set(seeds)) == len(seeds)  # a fresh seed every time: no replayable key
    assert one(uds, b"\x27\x01", 1.0 + uds.p.lockout_s - 0.01) == b"\x7f\x27\x37"
    seed = one(uds, b"\x27\x01", 1.0 + uds.p.lockout_s)[2:]  # the 10 s have passed
    assert seed not in seeds
    key = (int.from_bytes(seed, "big") ^ uds.p.key_mask).to_bytes(4, "big")
    assert one(uds, b"\x27\x02" + key, 11.0) == b"\x67\x02"


def test_routine_stop_and_results_formats(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds)
    assert one(uds, b"\x31\x02\x02\x01") == b"\x7f\x31\x24"  # stop: nothing running
    assert one(uds, b"\x31\x02\x02\x02") == b"\x7f\x31\x24"
    k27 = tcu.p.elements.index("K27")
    assert one(uds, b"\x31\x01\x02\x02" + bytes((k27,))) == b"\x7f\x31\x78"
    record = b"\x01" + bytes(8)  # no plant values: no plateau
    assert uds.poll(4.0, None) == [b"\x71\x01\x02\x02" + record]  # past the 3.75 s
    # results: 71 03 + RID + record, whatever follows the RID in the request
    assert one(uds, b"\x31\x03\x02\x02\xff") == b"\x71\x03\x02\x02" + record


def test_security_key_sequence_and_attempt_counter(uds: UdsServer) -> None:
    one(uds, b"\x10\x03")

    def seed() -> int:
        return int.from_bytes(one(uds, b"\x27\x01", 0.0)[2:], "big")

    def key(s: int, flip: int = 0) -> bytes:
        return b"\x27\x02" + (s ^ uds.p.key_mask ^ flip).to_bytes(4, "big")

    assert one(uds, b"\x27\x02\x01\x02") == b"\x7f\x27\x24"  # no seed: sequence before length
    s = seed()
    assert one(uds, b"\x27\x02\x01\x02") == b"\x7f\x27\x13"  # a key is four bytes
    assert one(uds, key(s, 1)) == b"\x7f\x27\x35"  # the short key did not use the seed up
    assert one(uds, key(s)) == b"\x7f\x27\x24"  # a wrong key uses the seed up
    assert one(uds, key(seed())) == b"\x67\x02"  # one wrong attempt so far, then success
    assert one(uds, key(s)) == b"\x7f\x27\x24"  # the seed is used up by the success too
    one(uds, b"\x10\x03")  # relock: the success reset the attempt counter
    assert [one(uds, key(seed(), 1)) for _ in range(3)] == [b"\x7f\x27\x35"] * 2 + [b"\x7f\x27\x36"]
    t = uds.p.lockout_s
    for expected in (b"\x7f\x27\x35", b"\x7f\x27\x35", b"\x7f\x27\x36"):  # counter reset too
        s = int.from_bytes(one(uds, b"\x27\x01", t)[2:], "big")
        assert one(uds, key(s, 1), t) == expected


def test_session_timing_parameters_are_unsigned(tcu: Tcu) -> None:
    """P2 (1 ms) and P2* (10 ms) as uint16 (ISO 14229-1 table 34): the top of the range."""
    from bench_server.ecu.uds.server import UdsParams, UdsServer

    uds = UdsServer(tcu, UdsParams(p2_ms=0xFFFF, p2_star_ms=655_350))
    assert one(uds, b"\x10\x03") == b"\x50\x03\xff\xff\xff\xff"


def test_plateau_element_index_is_checked(uds: UdsServer, tcu: Tcu) -> None:
    unlock(uds)
    n = len(tcu.p.elements)
    assert one(uds, b"\x31\x01\x02\x02" + bytes((n,))) == b"\x7f\x31\x31"  # one past the last
    assert uds.routine is None
