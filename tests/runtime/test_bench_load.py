"""``bench timing --load``: the load generators' specs, the goals, one short loaded run."""

from __future__ import annotations

import pytest

from bench_server.benchmarks import load, timing

READY = {
    "socketcand": "tcp://127.0.0.1:41659 bus vcan0",
    "control": "tcp://127.0.0.1:38697",
    "modbus": "tcp://127.0.0.1:43375 unit 1, 0-based, 31 tags",
    "opcua": "opc.tcp://127.0.0.1:40001 ns 'urn:bench-server:plc' (ns=2), node ids s=<tag>",
    "telemetry": "tcp://127.0.0.1:33157",
}


def test_specs_come_from_what_the_ready_callback_is_handed() -> None:
    s = load.specs(READY, "full", until=100.0)
    assert set(s) == {"telemetry", "modbus", "opcua", "uds"}
    assert s["modbus"] | {"until": 0} == {
        "port": 43375, "unit": 1, "clients": 10, "rate_hz": 100.0, "until": 0,
    }  # fmt: skip
    assert s["opcua"]["url"] == "opc.tcp://127.0.0.1:40001"
    assert s["opcua"]["namespace"] == "urn:bench-server:plc"
    assert (s["uds"]["port"], s["uds"]["channel"]) == (41659, "vcan0")
    assert s["telemetry"]["endpoint"] == "tcp://127.0.0.1:33157"
    assert all(v["until"] == 100.0 - load.MARGIN_S for v in s.values())
    assert set(load.specs(READY, "none", until=1.0)) == {"telemetry"}


def test_tally_percentiles_and_errors() -> None:
    t = load.Tally(2, 10.0)
    for ms in range(1, 101):
        t.ok(ms / 1e3)
    t.error("one")
    t.error("two")
    r = t.result()
    assert (r["requests"], r["errors"], r["first_error"]) == (100, 2, "one")
    assert r["latency_p50_ms"] == pytest.approx(50.5)
    assert load.Tally(1, None).result()["latency_p99_ms"] is None


def _run(ct_p99: float, ct_p999: float, exec_p99: float = 100.0) -> dict[str, object]:
    out: dict[str, object] = {
        "server": {"p99_us": 60.0, "overruns": 3, "late_over_period": 2, "exec_p99_us": exec_p99}
    }
    ct = {"p99_us": ct_p99, "p999_us": ct_p999, "overruns": 4}
    notes: list[str] = []
    timing.compare(out, {"p99_us": 50.0, "p999_us": 90.0}, ct, notes)
    out["notes"] = notes
    return out


def test_goals_side_by_side() -> None:
    out = _run(50.0, 100.0)
    assert out["late_cycles"] == {
        "server_overruns": 3, "server_late_over_period": 2, "cyclictest_overruns": 4,
    }  # fmt: skip
    assert timing.goals(out, alone=False) == {
        "ratio_p99 <= 1": True,
        "ratio_p999 <= 1.5": True,
        "exec_p99_us <= 150": True,
        "overruns <= cyclictest late": True,
    }
    assert timing.goals(_run(40.0, 50.0, 200.0), alone=True) == {
        "ratio_p99 <= 1.5": True,
        "exec_p99_us <= 150": False,
        "overruns <= cyclictest late": True,
    }


def test_a_percentile_past_cyclictests_histogram_gives_no_ratio() -> None:
    out = _run(50.0, float(timing.OVERFLOW_US))
    assert "ratio_p999" not in out
    assert out["notes"]
    assert timing.goals(out, alone=False)["ratio_p999 <= 1.5"] is None


@pytest.mark.slow_uncompiled
def test_a_short_run_under_full_load() -> None:
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params

    cfg = load_config(None)
    res = timing.run(cfg, load_bench_params(cfg), 2.0, "other", timing.Setup("full", "single"))
    assert res["exit_code"] == 0
    assert res["processes"] == "single"
    lo = res["load"]
    assert lo["level"] == "full"
    for kind in ("telemetry", "modbus", "opcua", "uds"):
        assert lo[kind]["requests"] > 0, lo[kind]
        assert {"clients", "rate_hz", "errors", "latency_p50_ms", "latency_p99_ms"} <= set(lo[kind])
    for kind in ("telemetry", "modbus", "opcua", "uds"):  # the clients ask, the server answers
        assert lo[kind]["errors"] == 0, lo[kind]
    assert lo["opcua"]["nodes"] > 0
    # port 0 with the fault layer on: a free port, not OPC UA's 4840
    assert ":4840 " not in res["options"]["opcua"]["detail"]
    assert lo["modbus"]["clients"] == 10
    assert "exec_p99_us" in res["server"]
    assert set(res["goals"]) == {
        "ratio_p99 <= 1", "ratio_p999 <= 1.5", "exec_p99_us <= 150", "overruns <= cyclictest late",
    }  # fmt: skip


def test_alone_takes_no_load(capsys: pytest.CaptureFixture[str]) -> None:
    from bench_server.cli import main

    assert main(["bench", "timing", "--alone", "--load", "full", "--seconds", "1"]) == 2
    assert "--alone" in capsys.readouterr().err
