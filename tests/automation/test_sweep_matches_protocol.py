"""The in-process sweep and the protocol procedure give the same verdicts for the same tau.

The automation's ``overlap_upshift`` runs against ``bench-server run`` over Modbus/TCP and
socketcand (UDS over ISO-TP), ``bench-server sweep`` runs the same steps in process; for the
good unit and for a slow-filling K27 (injected live into the server, from ``[uut]`` for the
sweep), at tau values that pass and that fail (300 ms: on the off-going element's tie-up
time alone, measured from Modbus samples there and every cycle here), every step's verdict
must agree.  The dip limit is 200 N*m in both, so that the long sleep fails on it clearly
(251 N*m) rather than within a newton of the smoke plan's 250.
"""

from __future__ import annotations

import subprocess
import sys
from typing import TYPE_CHECKING, Any

import pytest

from automation.matrix import Server
from bench_server.config.loader import load_config
from tests.helpers.shift_plan import run_shift

if TYPE_CHECKING:
    from pathlib import Path

DIP_LIMIT = 200.0
TAUS = (150, 250, 300, 800)
STEPS = (
    "pass_synchronised", "pass_sync_time", "pass_torque_dip", "pass_torque_peak", "pass_tie_up",
)  # fmt: skip
#: the routine answers its sync time in whole ms from its own cycle count; the two benches
#: reach the shift's operating point by different paths (reset vs init ramps), so the state
#: at the routine start differs in its last digits -- a few cycles, not tens; and the TCU
#: sees synchronisation through its speed sensors, sampled every 20 ms on a grid whose phase
#: to the routine's start differs between the two benches: one sample period more
SYNC_AGREEMENT_MS = 5.0 + 1e3 * load_config().sensors.sample_period_s


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Any:
    s = Server(tmp_path_factory.mktemp("sweep-vs-protocol"))
    yield s
    s.proc.terminate()
    s.proc.wait(30)


def protocol(server: Server, tmp: Path, tau: int) -> dict[str, Any]:
    shift = run_shift(server, tmp, "overlap_upshift", tau, f"max_torque_dip_nm = {DIP_LIMIT}\n")
    # the shift's own steps (its oil precondition is no verdict of the sweep's)
    steps = [s for s in shift["steps"] if not s["name"].startswith("oil temperature")]
    return {
        **{name: s["passed"] for name, s in zip(STEPS, steps, strict=True)},
        "sync_time_ms": steps[1]["value"],
        "verdict": "pass" if shift["passed"] else "fail",
    }


def in_process(tmp: Path, defect: str | None) -> dict[int, dict[str, Any]]:
    cfg = tmp / "sweep.toml"
    uut = f'{{ kind = "{defect}", element = "K27" }}' if defect else ""
    cfg.write_text(f"[uut]\ndefects = [{uut}]\n")
    out = tmp / f"sweep-{defect}"
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "sweep", "--config", str(cfg), "--param",
         f"tau={','.join(map(str, TAUS))}", "--param", f"max_torque_dip_nm={DIP_LIMIT}",
         "--out", str(out), "--no-figures"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    from bench_server.sweep.report import read_csv

    rows = {}
    for r in read_csv(out / "results.csv"):
        rows[round(float(r["tau_ms"]))] = {
            **{k: r[k] == "True" for k in STEPS},
            "sync_time_ms": float(r["sync_time_ms"]) if r["sync_time_ms"] else None,
            "verdict": r["verdict"],
        }
    return rows


@pytest.mark.parametrize("defect", [None, "slow_fill"], ids=["good unit", "slow fill K27"])
def test_in_process_and_protocol_verdicts_agree(
    server: Server, tmp_path: Path, defect: str | None
) -> None:
    if defect:
        assert server.request({"cmd": "inject_fault", "fault": defect, "element": "K27"})["ok"]
    try:
        wire = {tau: protocol(server, tmp_path, tau) for tau in TAUS}
    finally:
        assert server.request({"cmd": "inject_fault", "fault": "none"})["ok"]
    local = in_process(tmp_path, defect)
    verdicts = []
    for tau in TAUS:
        w, s = wire[tau], local[tau]
        assert {k: w[k] for k in (*STEPS, "verdict")} == {k: s[k] for k in (*STEPS, "verdict")}, (
            tau, w, s,
        )  # fmt: skip
        assert abs(w["sync_time_ms"] - s["sync_time_ms"]) <= SYNC_AGREEMENT_MS, (tau, w, s)
        verdicts.append(s["verdict"])
    # the cases are not all alike: each condition has a passing or a failing tau as designed
    if defect is None:
        assert verdicts == ["pass", "pass", "fail", "fail"]  # 300: the tie-up, as in the paper
    else:
        assert verdicts == ["fail"] * len(TAUS)
