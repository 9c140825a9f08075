"""One overlap shift of the reference automation against a running server: init, then the shift."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from automation.matrix import Server

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "automation" / "plans" / "smoke.toml"


def run_shift(server: Server, tmp: Path, procedure: str, tau: int, extra: str = "") -> Any:
    """Run ``init`` and ``procedure`` at ``tau`` (ms); return the shift's report.

    :param extra: more lines of the procedure's plan section (TOML).
    """
    plan = tmp / f"{procedure}-tau{tau}.toml"
    plan.write_text(
        f'extends = "{PLAN}"\ndbc_file = "{ROOT / "configs" / "tcu_eol.dbc"}"\n'
        f'procedures = ["init", "{procedure}"]\n'
        f"[{procedure}]\ntau_ms = {tau}\n{extra}"
    )
    out = tmp / f"{procedure}-tau{tau}.json"
    p = subprocess.run(
        [sys.executable, "-m", "automation", "run", str(plan), "--modbus-port",
         str(server.modbus_port), "--can-port", str(server.can_port), "--json", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.exists(), p.stdout + p.stderr
    init, shift = json.loads(out.read_text())["procedures"]
    assert init["passed"], init
    assert shift["error"] is None, shift
    return shift
