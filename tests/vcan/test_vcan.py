"""The real-kernel smoke test: natively where vcan exists, else inside the vcan-vm guest."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "tests" / "vcan" / "guest_smoke.py"
NATIVE = "vcanbs0"


def _native_vcan() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    add = subprocess.run(
        ["ip", "link", "add", "dev", NATIVE, "type", "vcan"], capture_output=True, check=False
    )
    if add.returncode != 0:
        return False
    subprocess.run(["ip", "link", "set", "up", NATIVE], check=True)
    return True


def _result(stdout: str) -> dict:
    # the guest console may put terminal escapes before the marker on the same line
    lines = [ln[ln.index("VCAN-SMOKE ") :] for ln in stdout.splitlines() if "VCAN-SMOKE " in ln]
    assert lines, f"no smoke result in the output:\n{stdout[-3000:]}"
    return json.loads(lines[-1].split(" ", 1)[1])


def test_smoke_on_real_vcan() -> None:
    if _native_vcan():
        try:
            proc = subprocess.run(
                [sys.executable, str(SMOKE), NATIVE],
                capture_output=True,
                text=True,
                timeout=600,
                check=False,
            )
        finally:
            subprocess.run(["ip", "link", "del", NATIVE], check=False)
        res = _result(proc.stdout)
    else:
        if os.geteuid() != 0:
            pytest.skip("no vcan on this host and not root: cannot install qemu for the vcan guest")
        missing = [
            t for t in ("qemu-system-x86_64", "busybox", "candump") if shutil.which(t) is None
        ]
        if missing:
            pytest.skip(f"vcan guest needs {', '.join(missing)} (make test installs them as root)")
        proc = subprocess.run(
            [str(ROOT / "tools" / "vcan-vm"), "--timeout", "900", "--env", "NUMBA_DISABLE_JIT=1",
             "--", str(ROOT / ".venv" / "bin" / "python"), str(SMOKE)],
            capture_output=True, text=True, timeout=1000, cwd=ROOT, check=False,
        )  # fmt: skip
        if proc.returncode == 4:
            pytest.skip(f"vcan guest could not be prepared: {proc.stderr.strip()[-300:]}")
        res = _result(proc.stdout)
    assert res.get("error") is None, json.dumps(res, indent=1)
    assert res["vin"] == "WDD2050001A000001"  # UDS over can-isotp on socketcan
    assert res["io"].startswith("6f020103")  # 0x2F accepted
    assert res["candump_181_frames"] == 3  # can-utils saw the status frames
    assert res["matrix"]["rx_ok"] >= 1  # the cansend command frame was accepted
    assert res["server_exit"] == 0
