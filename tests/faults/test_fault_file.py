"""Fault schedules: bad files are refused at start with the file, the field and the reason."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import TYPE_CHECKING

import pytest

from bench_server.cli import main

if TYPE_CHECKING:
    from pathlib import Path

BAD = {
    "unknown endpoint": (
        '[[fault]]\nendpoint = "profibus"\nkind = "delay"\ndelay_ms = 3\n',
        "fault.0.endpoint",
        "'modbus', 'opcua', 's7', 'socketcand', 'can' or 'uds'",
    ),
    "negative delay": (
        '[[fault]]\nendpoint = "can"\nkind = "delay"\ndelay_ms = -2.0\n',
        "fault.0.delay_ms",
        "greater than or equal to 0",
    ),
    "probability above one": (
        'seed = 1\n[[fault]]\nendpoint = "modbus"\nkind = "loss"\nprobability = 1.5\n',
        "fault.0.probability",
        "less than or equal to 1",
    ),
    "unknown trigger signal": (
        '[[fault]]\nendpoint = "can"\nkind = "drop"\n'
        '[[fault]]\nendpoint = "can"\nkind = "drop"\nwhen = "pressure > 3"\n',
        "fault.1.when",
        "unknown trigger signal 'pressure'",
    ),
    "unknown gear": (
        '[[fault]]\nendpoint = "uds"\nkind = "loss"\nuntil = "gear = 12"\n',
        "fault.0.until",
        "no gear '12'",
    ),
    "kind of another endpoint": (
        '[[fault]]\nendpoint = "uds"\nkind = "babble"\n',
        "fault.0",
        "uds has no fault kind 'babble'",
    ),
    "unknown field": (
        '[[fault]]\nendpoint = "modbus"\nkind = "stall"\nlatency_ms = 3\n',
        "fault.0.latency_ms",
        "Extra inputs are not permitted",
    ),
    "endpoint switched off": (
        '[[fault]]\nendpoint = "opcua"\nkind = "stall"\n',
        "fault.0.endpoint",
        "opcua is switched off",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_check_config_refuses_a_bad_schedule(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, field, reason = BAD[case]
    (tmp_path / "faults.toml").write_text(text)
    cfg = tmp_path / "bench.toml"
    cfg.write_text('[faults]\nfile = "faults.toml"\n[opcua]\nenabled = false\n')
    assert main(["check-config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'faults.toml'}: {field}: " in err
    assert reason in err


def test_run_refuses_a_bad_schedule_before_serving(tmp_path: Path) -> None:
    bad = tmp_path / "f.toml"
    bad.write_text(BAD["probability above one"][0])
    proc = subprocess.run(
        [sys.executable, "-m", "bench_server", "run", "--faults", str(bad), "--duration", "1",
         "--timing-log", str(tmp_path / "t.bstl")],
        capture_output=True, text=True, check=False, env={**os.environ, "PYTHONWARNINGS": "ignore"},
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{bad}: fault.0.probability: Input should be less than or equal to 1" in proc.stderr
    assert "ready" not in proc.stderr


def test_a_good_schedule_passes_check_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "faults.toml").write_text(
        'seed = 4\n[[fault]]\nendpoint = "modbus"\nkind = "delay"\ndelay_ms = 5.0\n'
        'jitter = "histogram"\n[fault.histogram]\nedges_ms = [0.0, 1.0, 4.0]\ncounts = [3, 1]\n'
        '[[fault]]\nendpoint = "can"\nkind = "drop"\nframe_ids = [0x181]\nwhen = "gear = 4"\n'
        "burst = {p_gb = 0.01, p_bg = 0.5}\n"
    )
    cfg = tmp_path / "bench.toml"
    cfg.write_text('[faults]\nfile = "faults.toml"\n')
    assert main(["check-config", str(cfg)]) == 0
    assert capsys.readouterr().out.strip() == f"{cfg}: ok"
