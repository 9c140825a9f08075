"""A running ``bench-server run`` with its web HMI on a free port, for the HMI's tests.

The server is the real one (split mode unless the extra TOML says otherwise), with only the
endpoints the HMI tests look at: the HMI, the control socket, telemetry and the fault layer;
the token is fixed by the configuration so that a test can use it and leave it out.
"""

from __future__ import annotations

import contextlib
import re
import subprocess
import sys
from typing import TYPE_CHECKING, Any

from bench_server.benchmarks.common import control, free_ports
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

TOKEN = "hmi-test-token-0123456789"


class HmiBench:
    """The server, its HMI address, control socket and telemetry."""

    def __init__(self, proc: subprocess.Popen[str], url: str, ctl: str, tele: str) -> None:
        self.proc, self.url, self.ctl, self.tele = proc, url, ctl, tele
        self.token = TOKEN
        self.modbus_port = self.can_port = 0  # with ``automation``: where it connects

    def request(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """A control-socket request that must succeed; its result."""
        reply = control(self.ctl, cmd)
        assert reply["ok"], reply
        result: dict[str, Any] = reply["result"]
        return result

    def status(self) -> dict[str, Any]:
        """The control socket's ``status`` reply."""
        return self.request({"cmd": "status"})


@contextlib.contextmanager
def hmi_bench(tmp: Path, extra: str = "", automation: bool = False) -> Iterator[HmiBench]:
    """Start the server, wait until it runs, yield it; stop it cleanly (exit code 0).

    :param extra: lines of the ``[hmi]`` section, then more sections.
    :param automation: serve Modbus and socketcand too (on free ports), for the automation.
    """
    port, modbus, can, c, t = free_ports(5)
    ctl, tele = f"tcp://127.0.0.1:{c}", f"tcp://127.0.0.1:{t}"
    fieldbus = f"port = {modbus}" if automation else "enabled = false"
    (tmp / "bench.toml").write_text(
        f'[telemetry]\nendpoint = "{tele}"\n[control]\nendpoint = "{ctl}"\n'
        f"[socketcand]\nport = {can if automation else 0}\n[modbus]\n{fieldbus}\n"
        "[opcua]\nenabled = false\n[s7]\nenabled = false\n[doip]\nenabled = false\n"
        f'[hmi]\nport = {port}\ntoken = "{TOKEN}"\n{extra}'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--config", str(tmp / "bench.toml"),
         "--timing-log", str(tmp / "t.bstl")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    seen: list[str] = []
    while not any(line.startswith("bench-server: ready") for line in seen[-1:]):
        seen.append(proc.stderr.readline())
        if not seen[-1] and proc.poll() is not None:
            raise AssertionError(f"server exited {proc.returncode}: {''.join(seen)}")
    found = re.search(r"hmi (http://\S+/)", seen[-1])
    assert found is not None, seen[-1]
    b = HmiBench(proc, found.group(1), ctl, tele)
    b.modbus_port, b.can_port = (modbus, can) if automation else (0, 0)
    try:
        assert wait_for(lambda: b.status()["sim_time_s"] >= 0.5)
        yield b
    finally:
        with contextlib.suppress(Exception):
            b.request({"cmd": "stop"})
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert proc.returncode == 0, proc.stderr.read()
