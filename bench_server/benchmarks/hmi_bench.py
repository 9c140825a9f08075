"""``bench-server bench hmi``: what browsers on the web HMI cost the cycle.

One ``bench-server run`` (split mode, every endpoint on, on free ports) is measured in four
phases of ``seconds`` each: no browser; ``browsers`` headless Debian chromium processes on a
page (the overview by default; each its own profile, the page's charts running); the same and
a WebSocket client that has stopped reading (``with_stalled``); no browser again. Per
phase: the cycle's wake latency p99 and overruns from the timing log, the server's CPU (the
cycle's process and the endpoints' process, from /proc), the endpoint process' RSS; with the
browsers, the WebSocket messages and bytes each was sent (the HMI's own counters).

The goal of the issue: wake p99 with the browsers at most 1.2 times without.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import cpu_s, cycle_phase, free_ports
from bench_server.runtime.timing_log import read_log

#: how Debian's chromium runs here: headless, no sandbox (root), nothing from the network
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--no-first-run", "--disable-sync", "--disable-quic",
    "--window-size=1280,800", "--mute-audio",
)  # fmt: skip


def chromium() -> str | None:
    """Return the path of Debian's chromium, or None."""
    return shutil.which("chromium") or (
        "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
    )


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _config(d: Path) -> tuple[Path, str, int]:
    p = free_ports(8)
    ctl = f"tcp://127.0.0.1:{p[0]}"
    (d / "bench.toml").write_text(
        f'[telemetry]\nendpoint = "tcp://127.0.0.1:{p[1]}"\n[control]\nendpoint = "{ctl}"\n'
        f"[socketcand]\nport = {p[2]}\n[modbus]\nport = {p[3]}\n"
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{p[4]}"\n[s7]\nport = {p[5]}\n'
        f"[doip]\ntcp_port = {p[6]}\nudp_port = 0\n[hmi]\nport = {p[7]}\n"
    )
    return d / "bench.toml", ctl, p[7]


def _browser(exe: str, url: str, profile: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", url],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def stalled_client(host: str, port: int) -> socket.socket:
    """Return a WebSocket client of the HMI that has done its handshake and never reads."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, port))
    s.sendall(
        f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        "Sec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    if s.recv(12) != b"HTTP/1.1 101":
        s.close()
        raise ConnectionError("the HMI refused the WebSocket")
    return s


def _tree_cpu_s(pid: int) -> float:
    """CPU seconds of a process and its children (a chromium and its renderers)."""
    total = cpu_s(pid)
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return total
    return total + sum(_tree_cpu_s(int(k)) for k in kids)


def run(
    seconds: float, browsers: int, fifo: int | None = None, page: str = "overview"
) -> dict[str, Any]:
    """Measure the four phases; return the JSON document (``error`` if it could not).

    :param fifo: the cycle's SCHED_FIFO priority (None: SCHED_OTHER, the default server).
    :param page: the HMI page the browsers show.
    """
    res: dict[str, Any] = {
        "seconds_per_phase": seconds, "browsers": browsers, "page": page,
        "sched": "other" if fifo is None else f"fifo {fifo}",
    }  # fmt: skip
    exe = chromium()
    if exe is None:
        res["error"] = "chromium not found: apt-get install chromium (Debian's package)"
        return res
    res["browser"] = subprocess.run(
        [exe, "--version"], capture_output=True, text=True, check=False
    ).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        cfg, ctl, port = _config(d)
        log = d / "t.bstl"
        rt = () if fifo is None else ("--fifo", str(fifo))
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
             "--timing-log", str(log), *rt],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        tabs: list[subprocess.Popen[bytes]] = []
        try:
            url = f"http://127.0.0.1:{port}/{page}"
            marks = _phases(res, proc, ctl, (port, url), exe, d, seconds, browsers, tabs)
        finally:
            procs: list[subprocess.Popen[Any]] = [*tabs, proc]
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        if marks is None:
            return res
        _, recs = read_log(log)
    _summary(res, marks, recs, seconds, browsers)
    return res


Mark = tuple[int, float, dict[str, Any]]


def _phases(
    res: dict[str, Any], proc: subprocess.Popen[str], ctl: str, where: tuple[int, str], exe: str,
    d: Path, seconds: float, browsers: int, tabs: list[subprocess.Popen[bytes]],
) -> dict[str, Mark] | None:  # fmt: skip
    """Run the phases on the started server; the marks at each phase's start and end."""
    assert proc.stderr is not None
    seen = [""]
    while not seen[-1].startswith("bench-server: ready"):
        seen.append(proc.stderr.readline())
        if not seen[-1] and proc.poll() is not None:
            res["error"] = f"server did not start: {''.join(seen)[-2000:]}"
            return None
    threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep it drained

    def status() -> dict[str, Any]:
        result: dict[str, Any] = request(ctl, {"cmd": "status"})["result"]
        return result

    ep = status()["processes"]["endpoint_pid"]
    marks: dict[str, Mark] = {}
    rss: dict[str, float | None] = {}

    def phase(name: str) -> None:
        st = status()
        marks[name + ".start"] = (st["cycle"], cpu_s(proc.pid) + cpu_s(ep), st["hmi"])
        time.sleep(seconds)
        st = status()
        marks[name + ".end"] = (st["cycle"], cpu_s(proc.pid) + cpu_s(ep), st["hmi"])
        rss[name] = _rss_mb(ep)

    time.sleep(5.0)  # past the start-up
    phase("without")
    port, url = where
    tabs.extend(_browser(exe, url, d / f"profile{i}") for i in range(browsers))
    deadline = time.monotonic() + 60.0
    while status()["hmi"]["clients"] < browsers:
        if time.monotonic() > deadline:
            res["error"] = f"{browsers} browsers did not connect within 60 s"
            return None
        time.sleep(0.2)
    time.sleep(5.0)  # chromium's start (seconds of both cores) is over, the pages drawn
    b_cpu = sum(_tree_cpu_s(t.pid) for t in tabs)
    phase("with_browsers")
    res["browser_cpu_percent_each"] = (
        100.0 * (sum(_tree_cpu_s(t.pid) for t in tabs) - b_cpu) / seconds / browsers
    )
    stalled = stalled_client("127.0.0.1", port)  # and one that stops reading
    time.sleep(2.0)
    phase("with_stalled")
    stalled.close()
    for t in tabs:
        t.terminate()
    for t in tabs:
        t.wait(10)
    time.sleep(2.0)
    phase("without_after")
    res["endpoint_rss_mb"] = rss
    request(ctl, {"cmd": "stop"})
    res["server_exit_code"] = proc.wait(30)
    return marks


def _summary(
    res: dict[str, Any], marks: dict[str, Mark], recs: Any, seconds: float, browsers: int
) -> None:
    """Each phase's figures, the ratios and the rates per browser, into ``res``."""
    for name in ("without", "with_browsers", "with_stalled", "without_after"):
        (ca, ta, _), (cb, tb, _) = marks[name + ".start"], marks[name + ".end"]
        ph = cycle_phase(recs, ca, cb)
        res[name] = {
            "cycles": ph["cycles"], "overruns": ph["overruns"],
            "wake_p99_us": ph["wake_latency_p99_us"], "exec_p99_us": ph["exec_p99_us"],
            "server_cpu_percent": 100.0 * (tb - ta) / seconds,
        }  # fmt: skip
    h0, h1 = marks["with_browsers.start"][2], marks["with_browsers.end"][2]
    c0, c1 = h0["per_client"], h1["per_client"]
    if len(c0) == len(c1) == browsers:
        res["messages_per_s"] = [
            (b["sent"] - a["sent"]) / seconds for a, b in zip(c0, c1, strict=True)
        ]
        res["bytes_per_s"] = [
            (b["bytes"] - a["bytes"]) / seconds for a, b in zip(c0, c1, strict=True)
        ]
    else:
        res["error"] = f"browsers reconnected during the phase ({len(c0)} -> {len(c1)})"
    res["dropped"] = {
        "with_browsers": h1["dropped"] - h0["dropped"],
        "with_stalled": marks["with_stalled.end"][2]["dropped"] - h1["dropped"],
    }
    without, with_ = res["without"]["wake_p99_us"], res["with_browsers"]["wake_p99_us"]
    res["ratio_p99"] = with_ / without if without else None
    quiet = min(res["without"]["server_cpu_percent"], res["without_after"]["server_cpu_percent"])
    res["cpu_percent_per_browser"] = (res["with_browsers"]["server_cpu_percent"] - quiet) / browsers
    res["goals"] = {"ratio_p99_le_1_2": res["ratio_p99"] is not None and res["ratio_p99"] <= 1.2}
