"""The real-kernel smoke test: natively where vcan exists, else inside the vcan-vm guest.

It skips only when this machine cannot run it (not root, a tool not installed, no kernel
package reachable through apt), each time naming the cause.  Anything that goes wrong in the
guest -- it does not boot, a command fails, the reference automation gives a FAIL verdict --
fails the test.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "tests" / "vcan" / "guest_smoke.py"
VCAN_VM = ROOT / "tools" / "vcan-vm"
NATIVE = "vcanbs0"
#: where guest_smoke.py has the automation write its verdicts (the project is shared)
AUTOMATION_JSON = ROOT / ".vcan-vm" / "automation.json"
AUTOMATION_JUNIT = ROOT / ".vcan-vm" / "automation.xml"
#: the procedures of automation/plans/guest.toml
GUEST_PLAN = ["init", "ratio_check", "pressure_check", "speed_sensors"]
MISSING = 4  # vcan-vm: a prerequisite is missing on this machine (the only skip)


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


def _result(stdout: str) -> dict | None:
    # the guest console may put terminal escapes before the marker on the same line
    lines = [ln[ln.index("VCAN-SMOKE ") :] for ln in stdout.splitlines() if "VCAN-SMOKE " in ln]
    return json.loads(lines[-1].split(" ", 1)[1]) if lines else None


def _tail(proc: subprocess.CompletedProcess[str]) -> str:
    return f"stdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-2000:]}"


def _run_smoke() -> subprocess.CompletedProcess[str]:
    """The smoke script on a real vcan: natively if this kernel has one, else in the guest."""
    if _native_vcan():
        try:
            return subprocess.run(
                [sys.executable, str(SMOKE), NATIVE],
                capture_output=True, text=True, timeout=600, cwd=ROOT, check=False,
            )  # fmt: skip
        finally:
            subprocess.run(["ip", "link", "del", NATIVE], check=False)
    if os.geteuid() != 0:
        pytest.skip(
            "not root: this kernel has no vcan, and the vcan guest needs qemu-system-x86, "
            "busybox-static and can-utils, which make test installs only as root"
        )
    missing = [t for t in ("qemu-system-x86_64", "busybox", "candump") if shutil.which(t) is None]
    if missing:
        pytest.skip(
            f"not installed: {', '.join(missing)} (scripts/sysdeps.sh installs them as root)"
        )
    proc = subprocess.run(
        [str(VCAN_VM), "--timeout", "900", "--env", "NUMBA_DISABLE_JIT=1",
         "--", str(ROOT / ".venv" / "bin" / "python"), str(SMOKE)],
        capture_output=True, text=True, timeout=1000, cwd=ROOT, check=False,
    )  # fmt: skip
    if proc.returncode == MISSING:  # "no kernel package reachable: ..." or "<tool> not found"
        lines = proc.stderr.strip().splitlines()
        pytest.skip(f"vcan guest cannot be built here: {lines[-1] if lines else 'no reason given'}")
    return proc


def _diagnosis(res: dict) -> str:
    """The server's status as sampled in the guest while the automation ran, one line each."""
    rows = res.get("status_during_automation") or []
    return "\nserver status during the automation:\n" + "\n".join(json.dumps(r) for r in rows)


def _automation_verdict(diagnosis: str = "") -> dict:
    """The verdicts the automation wrote in the guest: its JSON report, cross-checked by JUnit.

    :param diagnosis: appended to a FAIL message (what the server said while the plan ran).
    """
    assert AUTOMATION_JSON.exists(), "the automation wrote no JSON report"
    report = json.loads(AUTOMATION_JSON.read_text())
    failed = [
        f"{p['name']}: {p['error'] or [s for s in p['steps'] if not s['passed']]}"
        for p in report["procedures"]
        if not p["passed"]
    ]
    assert not failed, "automation FAIL:\n" + "\n".join(failed) + diagnosis
    assert report["passed"] is True
    assert [p["name"] for p in report["procedures"]] == GUEST_PLAN
    assert all(p["steps"] for p in report["procedures"])
    suites = ET.parse(AUTOMATION_JUNIT).getroot().findall("testsuite")
    assert [s.get("name") for s in suites] == GUEST_PLAN
    assert [int(s.get("failures", "-1")) for s in suites] == [0] * len(GUEST_PLAN)
    assert [s.get("tests") for s in suites] == [str(len(p["steps"])) for p in report["procedures"]]
    return report


@pytest.mark.timeout(1100)  # the guest's own limit is 900 s; TCG on a busy host takes 3-5 min
def test_smoke_on_real_vcan() -> None:
    for stale in (AUTOMATION_JSON, AUTOMATION_JUNIT):
        stale.unlink(missing_ok=True)
    proc = _run_smoke()
    res = _result(proc.stdout)
    assert res is not None, f"no smoke result (exit code {proc.returncode}):\n{_tail(proc)}"
    assert res.get("error") is None, json.dumps(res, indent=1)
    assert res["automation_exit"] == 0, json.dumps(res, indent=1)
    _automation_verdict(_diagnosis(res))
    assert res["automation_passed"] is True  # what the guest read from the same report
    assert res["vin"] == "WDD2050001A000001"  # UDS over can-isotp on socketcan
    assert res["io"].startswith("6f020103")  # 0x2F accepted
    assert res["candump_181_frames"] == 3  # can-utils saw the status frames
    assert res["matrix"]["rx_ok"] >= 1  # the cansend command frame was accepted
    assert res["server_exit"] == 0
    # the guest's own verdict over all of the above, through vcan-vm's exit code
    assert proc.returncode == 0, f"smoke exit code {proc.returncode}:\n{_tail(proc)}"


def _fake_tools(tmp_path: Path, apt_cache: str, apt_get: str) -> dict[str, str]:
    """A PATH whose qemu/busybox/dpkg are the real ones or stubs, and apt as given."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    scripts = {"apt-cache": apt_cache, "apt-get": apt_get}
    for tool in ("qemu-system-x86_64", "busybox", "dpkg"):
        real = shutil.which(tool)
        scripts[tool] = f'exec {real} "$@"' if real else "exit 1"
    for name, body in scripts.items():
        (bin_dir / name).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / name).chmod(0o755)
    return {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}


def _vcan_vm_true(cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """Run ``tools/vcan_vm.py -- true`` with the fake apt tools of ``env``."""
    return subprocess.run(
        [sys.executable, str(ROOT / "tools" / "vcan_vm.py"), "--", "true"],
        capture_output=True, text=True, cwd=cwd, env=env, timeout=60, check=False,
    )  # fmt: skip


def test_vcan_vm_names_an_unreachable_kernel_package(tmp_path: Path) -> None:
    """No kernel package through apt is a missing prerequisite (exit 4), said as such."""
    env = _fake_tools(
        tmp_path,
        apt_cache="echo 'E: No packages found' >&2; exit 100",
        apt_get="exit 100",
    )
    proc = _vcan_vm_true(tmp_path, env)
    assert proc.returncode == MISSING, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "vcan-vm: no kernel package reachable: apt-cache depends linux-image-amd64: "
        "E: No packages found"
    )


def test_vcan_vm_fails_a_kernel_package_it_cannot_unpack(tmp_path: Path) -> None:
    """A downloaded but broken kernel package is a guest failure (exit 3), not a skip."""
    if shutil.which("dpkg") is None:
        pytest.skip("not installed: dpkg (a Debian host's package tool)")
    env = _fake_tools(
        tmp_path,
        apt_cache="echo 'linux-image-amd64'; echo '  Depends: linux-image-9.9.9-amd64'",
        apt_get="echo 'not a deb' > linux-image-9.9.9-amd64_9.9.9_amd64.deb",
    )
    proc = _vcan_vm_true(tmp_path, env)
    assert proc.returncode == 3, proc.stderr
    assert "vcan-vm: cannot build the guest from the kernel package: " in proc.stderr
    assert not (tmp_path / ".cache" / "vcan-vm" / "kernel").exists()  # nothing half-unpacked
