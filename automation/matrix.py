"""``bench-automation matrix``: a plan's detection matrix, measured on live servers.

Per worker one ``bench-server run`` on free loopback ports; for the good unit and for every
defect (injected over the server's control socket, ``inject_fault``) the whole plan runs as
``bench-automation run``; the matrix says which procedures failed.  The servers talk only
over loopback; with ``--workers 2`` two plans run at once (they mostly wait on the bench).
"""

from __future__ import annotations

import json
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zmq

if TYPE_CHECKING:
    from collections.abc import Sequence

GOOD = ("none", "")


def free_port() -> int:
    """Return a free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def free_ports(n: int) -> list[int]:
    """Return ``n`` distinct TCP ports free on 127.0.0.1 (all held until each is chosen)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


class Server:
    """``bench-server run`` on free loopback ports (a subprocess), with its control socket."""

    def __init__(self, tmp: Path, base: str = "", doip: str = "") -> None:
        """Write the configuration, start the server and wait until it is ready.

        :param base: TOML put first; :param doip: lines of its ``[doip]`` section.
        """
        ports = free_ports(6)  # distinct: two calls of free_port() may return the same one
        self.can_port, self.modbus_port, self.s7_port = ports[:3]
        self.doip_port, self.doip_udp_port = ports[3:5]
        self.control = f"tcp://127.0.0.1:{ports[5]}"
        self.log = tmp / "timing.bstl"
        self.tmp = tmp
        cfg = tmp / "bench.toml"
        cfg.write_text(
            base + "\n[telemetry]\nenabled = false\n"
            f'[control]\nendpoint = "{self.control}"\n'
            f"[socketcand]\nport = {self.can_port}\n"
            f"[modbus]\nport = {self.modbus_port}\n"
            f"[s7]\nport = {self.s7_port}\n"
            "[opcua]\nenabled = false\n[hmi]\nenabled = false\n"
            f"[doip]\ntcp_port = {self.doip_port}\nudp_port = {self.doip_udp_port}\n{doip}\n"
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
             "--timing-log", str(self.log)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stderr is not None
        deadline = time.monotonic() + 60
        seen = []
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            seen.append(line)
            if not line and self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {''.join(seen)}")
            if line.split()[1:2] == ["modbus"]:
                threading.Thread(target=self._drain, daemon=True).start()
                return
        self.stop()
        raise RuntimeError("server did not start in 60 s")

    def _drain(self) -> None:
        assert self.proc.stderr is not None
        for _ in self.proc.stderr:
            pass

    def request(self, cmd: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        """One control request (JSON over ZeroMQ REQ/REP)."""
        s: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.REQ)
        try:
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.RCVTIMEO, round(timeout_s * 1000))
            s.connect(self.control)
            s.send_json(cmd)
            reply = s.recv_json()
            if not isinstance(reply, dict):
                raise TypeError(f"control reply is no JSON object: {reply!r}")
            return reply
        finally:
            s.close()

    def automation(
        self, plan: Path, name: str, options: tuple[str, ...] = ()
    ) -> tuple[int, dict[str, Any], str]:
        """Run the whole plan against this server; exit code, JSON result, console text.

        :param options: more options of ``bench-automation run`` (``--plc s7`` takes this
            server's S7 port too, ``--uds-transport doip`` its DoIP port).
        """
        out, junit = self.tmp / f"{name}.json", self.tmp / f"{name}.xml"
        p = subprocess.run(
            [sys.executable, "-m", "automation", "run", str(plan),
             "--modbus-port", str(self.modbus_port), "--s7-port", str(self.s7_port),
             "--can-port", str(self.can_port), "--doip-port", str(self.doip_port),
             "--json", str(out), "--junit", str(junit), *options],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        if not out.exists():
            raise RuntimeError(f"the automation wrote no result: {p.stdout}{p.stderr}")
        res: dict[str, Any] = json.loads(out.read_text())
        failures = sum(int(s.get("failures", 0)) for s in ET.parse(junit).getroot())
        if (failures == 0) != res["passed"] or res["passed"] != (p.returncode == 0):
            raise RuntimeError(f"JUnit ({failures} failures), JSON and exit code disagree")
        return p.returncode, res, p.stdout

    def stop(self) -> None:
        """Terminate the server (SIGTERM, then kill)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@dataclass
class Row:
    """One unit's run of the plan: the procedures that failed, and the console text."""

    failing: set[str]
    passed: bool
    text: str
    result: dict[str, Any]


def failing(res: dict[str, Any]) -> set[str]:
    """Return the names of the procedures that did not pass."""
    return {p["name"] for p in res["procedures"] if not p["passed"]}


def _run_one(server: Server, plan: Path, defect: tuple[str, str]) -> Row:
    kind, element = defect
    if defect != GOOD:
        rep = server.request({"cmd": "inject_fault", "fault": kind, "element": element})
        if not rep.get("ok"):
            raise RuntimeError(f"inject_fault {kind} {element}: {rep}")
    try:
        _, res, text = server.automation(plan, f"{kind}-{element}")
    finally:
        if defect != GOOD:
            server.request({"cmd": "inject_fault", "fault": "none"})
    return Row(failing(res), bool(res["passed"]), text, res)


def measure(
    plan: Path, defects: Sequence[tuple[str, str]], workers: int = 1, base: str = ""
) -> dict[tuple[str, str], Row]:
    """Run the plan on the good unit and on every defect; ``workers`` servers at once."""
    todo: queue.Queue[tuple[str, str]] = queue.Queue()
    for d in (GOOD, *defects):
        todo.put(d)
    rows: dict[tuple[str, str], Row] = {}
    errors: list[BaseException] = []

    def work() -> None:
        with tempfile.TemporaryDirectory(prefix="bench-matrix-") as tmp:
            try:
                server = Server(Path(tmp), base)
            except BaseException as err:
                errors.append(err)
                return
            try:
                while True:
                    try:
                        d = todo.get_nowait()
                    except queue.Empty:
                        return
                    rows[d] = _run_one(server, plan, d)
            except BaseException as err:
                errors.append(err)
            finally:
                server.stop()

    threads = [threading.Thread(target=work) for _ in range(max(1, workers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return {d: rows[d] for d in (GOOD, *defects)}


def markdown(rows: dict[tuple[str, str], Row], procedures: Sequence[str]) -> str:
    """Return the matrix as a Markdown table: ✗ where a procedure failed."""
    head = "| defect | " + " | ".join(procedures) + " |"
    lines = [head, "|" + "---|" * (len(procedures) + 1)]
    for (kind, element), row in rows.items():
        label = "none (good unit)" if (kind, element) == GOOD else f"{kind} {element}"
        cells = ["✗" if p in row.failing else "" for p in procedures]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_defect(text: str) -> tuple[str, str]:
    """``kind:element`` -> ``(kind, element)``."""
    kind, sep, element = text.partition(":")
    if not sep or not kind or not element:
        raise ValueError(f"--defect takes kind:element, got {text!r}")
    return kind, element
