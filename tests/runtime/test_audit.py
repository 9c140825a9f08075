"""``bench-server audit``'s analysis on hand-made event logs: exact values."""

from __future__ import annotations

import json
from typing import Any

import pytest

from bench_server.core.errors import BenchValueError
from bench_server.runtime.audit import Pattern, audit, pair_intervals, read_events

HEADER = {"kind": "header", "version": 1, "cycle_s": 0.001, "t0_unix_ns": 0}


def w(t_ms: float, tag: str, value: Any, source: str = "modbus") -> dict[str, Any]:
    return {"t_s": t_ms / 1e3, "kind": "write", "source": source, "tag": tag, "value": value}


def can(t_ms: float, signal: str, value: float) -> dict[str, Any]:
    return {"t_s": t_ms / 1e3, "kind": "can_cmd", "signal": signal, "value": value}


def ev(t_ms: float, name: str) -> dict[str, Any]:
    return {"t_s": t_ms / 1e3, "kind": "event", "name": name}


def uds(t_ms: float, sid: int, response: int) -> dict[str, Any]:
    f = {"sid": sid, "did": None, "routine": None, "sub": None, "response": response}
    return {"t_s": t_ms / 1e3, "kind": "uds", **f}


def test_heartbeat_periods_and_jitter() -> None:
    rows = [w(t, "heartbeat", i) for i, t in enumerate((0, 100, 201, 300))]
    rows.insert(2, w(150, "input_torque_set_nm", 60.0))  # not a beat
    hb = audit(rows, {}).report["heartbeat"]
    assert hb["count"] == 4
    p = hb["period_ms"]
    assert (p["p50"], p["min"], p["max"], p["mean"]) == (100.0, 99.0, 101.0, 100.0)
    assert p["std"] == pytest.approx((2 / 3) ** 0.5, abs=1e-6)
    assert p["p99"] == pytest.approx(100.98, abs=1e-9)  # numpy's linear interpolation
    assert hb["jitter_ms"]["p99"] == 1.0  # |99 - 100|, |101 - 100|


def test_no_beats_gives_none_not_an_error() -> None:
    hb = audit([w(0, "heartbeat", 1)], {}).report["heartbeat"]
    assert hb["count"] == 1
    assert hb["period_ms"] == dict.fromkeys(("p50", "p99", "min", "max", "mean", "std"))
    assert hb["jitter_ms"] == {"p99": None}


def test_release_to_apply_pairs_a_release_with_the_next_apply_of_another_element() -> None:
    rows = [
        can(0, "pressure_bar.K81", 10.0),  # first values: no direction
        can(0, "pressure_bar.B08", 0.0),
        can(1000, "pressure_bar.K81", 0.0),  # released ...
        can(1250, "pressure_bar.B08", 10.0),  # ... B08 applied 250 ms after the release
        can(1310, "pressure_bar.B08", 12.0),  # B08 rises further: not an apply
        can(2000, "pressure_bar.B08", 0.0),  # released, then the same element again: no pair
        can(2100, "pressure_bar.B08", 10.0),
        can(3000, "pressure_bar.B08", 0.0),  # released and K81 applied in one frame: no pair
        can(3000, "pressure_bar.K81", 10.0),
        can(4000, "pressure_bar.K81", 0.0),  # released; the next apply is > 5 s later
        can(9500, "pressure_bar.B05", 0.0),
        can(9600, "pressure_bar.B05", 6.0),
        can(9700, "pump_enable", 1.0),
    ]
    pair = audit(rows, {}).report["pairs"]["release_to_apply"]
    assert pair["count"] == 1
    assert pair["interval_ms"] == {"p50": 250.0, "p99": 250.0, "min": 250.0, "max": 250.0}


def test_a_gap_longer_than_the_heartbeat_timeout_is_an_absence() -> None:
    rows = [w(0, "heartbeat", 1), w(100, "heartbeat", 2), w(1300, "heartbeat", 3),
            w(1400, "heartbeat", 4)]  # fmt: skip
    hb = audit(rows, {}).report["heartbeat"]
    assert hb["absences"] == 1
    assert hb["period_ms"]["max"] == 100.0
    assert audit(rows, {}, beat_timeout_s=2.0).report["heartbeat"]["period_ms"]["max"] == 1200.0


def test_apply_to_release_is_the_paper_s_tau() -> None:
    """C2 (K27) applied, the automation sleeps tau, C1 (K81) released; gear changes are not."""
    rows = [
        can(0, "pressure_bar.K81", 12.0),
        can(0, "pressure_bar.K27", 0.0),
        can(0, "pressure_bar.B08", 12.0),
        can(1000, "pressure_bar.K27", 6.0),  # on-coming applied ...
        can(1251, "pressure_bar.K81", 0.0),  # ... off-going released 251 ms later
        can(1700, "pressure_bar.K27", 12.0),  # the adjustment after synchronisation: no apply
        can(3000, "pressure_bar.K81", 12.0),  # back to 3rd in one frame: no overlap
        can(3000, "pressure_bar.K27", 0.0),
    ]
    pairs = audit(rows, {}).report["pairs"]
    assert pairs["apply_to_release"]["interval_ms"]["p50"] == 251.0
    assert pairs["apply_to_release"]["count"] == 1
    assert pairs["release_to_apply"]["count"] == 0


def test_release_to_apply_takes_writes_too() -> None:
    rows = [
        w(0, "pressure_bar.K81", 10.0, "control"),
        w(0, "pressure_bar.K27", 0.0, "control"),
        w(10, "pressure_bar.K81", 0.0, "control"),
        can(47, "pressure_bar.K27", 8.0),
    ]
    assert audit(rows, {}).report["pairs"]["release_to_apply"]["interval_ms"]["p50"] == 37.0


def test_user_pairs_with_edges_values_and_other_kinds() -> None:
    rows = [
        can(0, "pressure_bar.K81", 10.0),
        can(0, "pressure_bar.B08", 0.0),
        can(100, "pressure_bar.K81", 0.0),
        can(130, "pressure_bar.B08", 10.0),
        w(200, "heartbeat", 1),
        ev(260, "at_speed"),
        w(300, "heartbeat", 2),
        ev(420, "at_speed"),
        can(500, "park_request", 1.0),
        uds(520, 0x31, 0x71),
    ]
    pairs = {
        "shift": ("can_cmd:pressure_bar.K81:down", "can_cmd:pressure_bar.B08:up"),
        "beat": ("write:heartbeat", "event:at_speed"),
        "park": ("can_cmd:park_request=1", "uds:0x31=0x71"),
        "never": ("can_cmd:pressure_bar.B08:down", "event:at_speed"),
    }
    rep = audit(rows, {k: (Pattern.parse(a), Pattern.parse(b)) for k, (a, b) in pairs.items()})
    p = rep.report["pairs"]
    assert p["shift"] == {
        "interval_ms": {"p50": 30.0, "p99": 30.0, "min": 30.0, "max": 30.0},
        "count": 1,
    }
    assert p["beat"]["count"] == 2
    assert (p["beat"]["interval_ms"]["min"], p["beat"]["interval_ms"]["max"]) == (60.0, 120.0)
    assert p["park"]["interval_ms"]["p50"] == 20.0
    assert p["never"] == {"interval_ms": dict.fromkeys(("p50", "p99", "min", "max")), "count": 0}


def test_a_pattern_matching_both_ends_pairs_each_entry_with_the_next() -> None:
    rows = [w(t, "heartbeat", i) for i, t in enumerate((0, 40, 100))]
    a = Pattern.parse("write:heartbeat")
    assert pair_intervals(rows, a, a) == [40.0, 60.0]


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("event:plc_mode:RUNNING", Pattern("event", "plc_mode:RUNNING")),
        ("can_cmd:pressure_bar.K81:down", Pattern("can_cmd", "pressure_bar.K81", "down")),
        ("can_cmd:park_request=1", Pattern("can_cmd", "park_request", None, "1")),
        ("write:estop:=1", Pattern("write", "estop", None, "1")),
        ("uds:0x31", Pattern("uds", "49")),
        ("write:*:up", Pattern("write", "*", "up")),
    ],
)
def test_patterns(text: str, want: Pattern) -> None:
    assert Pattern.parse(text) == want


@pytest.mark.parametrize("text", ["heartbeat", "write:", "event:at_speed:up", "uds:service"])
def test_bad_patterns_are_refused_by_name(text: str) -> None:
    with pytest.raises(BenchValueError, match=f"pattern {text!r}"):
        Pattern.parse(text)


def test_reactions_from_each_event_to_the_next_command_beats_not_counted() -> None:
    rows = [
        ev(0, "plc_mode:RUNNING"),
        w(5, "heartbeat", 1),  # a beat is no reaction
        ev(10, "at_speed"),
        w(30, "output_speed_set_rad_s", 150.0),  # 30 ms after RUNNING, 20 ms after at_speed
        ev(100, "at_speed"),
        uds(150, 0x22, 0x62),
        ev(200, "tcu_timeout"),  # nothing after it
    ]
    r = audit(rows, {}).report["reactions"]
    assert r["plc_mode:RUNNING"]["ms"] == {"p50": 30.0, "p99": 30.0, "count": 1}
    assert r["at_speed"]["ms"] == {"p50": 35.0, "p99": 49.7, "count": 2}
    assert r["tcu_timeout"]["ms"] == {"p50": None, "p99": None, "count": 0}


def test_commands_and_faults() -> None:
    rows = [
        w(0, "heartbeat", 1),
        {"t_s": 0.5, "kind": "fault_start", "name": "drop", "endpoint": "modbus", "kind_": "loss"},
        can(600, "pump_enable", 1.0),
        {"t_s": 0.7, "kind": "fault_start", "name": "lag", "endpoint": "can", "kind_": "delay"},
        {"t_s": 1.5, "kind": "fault_end", "name": "drop", "endpoint": "modbus"},
        {"t_s": 1.55, "kind": "fault_end", "name": "lag", "endpoint": "opcua"},  # not that one
        uds(1600, 0x3E, 0x7E),
        uds(1601, 0x3E, 0x7E),
        {"t_s": 2.0, "kind": "fault_start", "name": "drop", "endpoint": "modbus"},
        {"t_s": 2.25, "kind": "fault_end", "name": "drop"},  # no endpoint: the one of that name
    ]
    rep = audit(rows, {}).report
    assert rep["commands"] == {"writes": 1, "can_cmd": 1, "uds": 2}
    assert rep["faults"] == [
        {"name": "drop", "start": 0.5, "end": 1.5},
        {"name": "lag", "start": 0.7, "end": None},
        {"name": "drop", "start": 2.0, "end": 2.25},
    ]


def _lines(*rows: dict[str, Any]) -> list[str]:
    return [json.dumps(r) + "\n" for r in rows]


def test_read_events_drops_a_torn_last_line() -> None:
    lines = [*_lines(HEADER, w(0, "heartbeat", 1)), '{"t_s": 0.1, "ki']
    head, rows = read_events(lines, "x.jsonl")
    assert head == HEADER
    assert rows == [w(0, "heartbeat", 1)]


@pytest.mark.parametrize(
    ("lines", "reason"),
    [
        ([], "empty, not a bench-server event log"),
        (["BSTIMLOG\x01\n"], "line 1 is not JSON"),
        (_lines(w(0, "heartbeat", 1)), "no header line, not a bench-server event log"),
        (_lines({**HEADER, "version": 2}), "unsupported event log version 2"),
        ([*_lines(HEADER), "[1, 2]\n"], "line 2 is not an event log entry"),
    ],
)
def test_read_events_refuses_what_is_not_an_event_log(lines: list[str], reason: str) -> None:
    with pytest.raises(BenchValueError) as err:
        read_events(lines, "run/x.jsonl")
    assert str(err.value) == f"run/x.jsonl: {reason}"
