"""``bench-server bench hmi``: what browsers on the web HMI cost the cycle.

One ``bench-server run`` (split mode, every endpoint on, on free ports) is measured in four
phases of ``seconds`` each: no browser; ``browsers`` headless Debian chromium processes on the
overview page (each its own profile, the page's charts running); the same and a WebSocket
client that has stopped reading (``with_stalled``); no browser again. Per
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


def run(seconds: float, browsers: int) -> dict[str, Any]:
    """Measure the three phases; return the JSON document (``error`` if it could not)."""
    res: dict[str, Any] = {"seconds_per_phase": seconds, "browsers": browsers}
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
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(cfg),
             "--timing-log", str(log)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stderr is not None
        tabs: list[subprocess.Popen[bytes]] = []
        try:
            seen = [""]
            while not seen[-1].startswith("bench-server: ready"):
                seen.append(proc.stderr.readline())
                if not seen[-1] and proc.poll() is not None:
                    res["error"] = f"server did not start: {''.join(seen)[-2000:]}"
                    return res
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep it drained

            def status() -> dict[str, Any]:
                result: dict[str, Any] = request(ctl, {"cmd": "status"})["result"]
                return result

            ep = status()["processes"]["endpoint_pid"]
            time.sleep(1.0)  # past the start-up cycles
            marks: list[tuple[int, float, dict[str, Any]]] = []

            def mark() -> None:
                st = status()
                marks.append((st["cycle"], cpu_s(proc.pid) + cpu_s(ep), st["hmi"]))

            mark()
            time.sleep(seconds)
            rss = [_rss_mb(ep)]
            url = f"http://127.0.0.1:{port}/overview"
            tabs = [_browser(exe, url, d / f"profile{i}") for i in range(browsers)]
            deadline = time.monotonic() + 60.0
            while status()["hmi"]["clients"] < browsers:
                if time.monotonic() > deadline:
                    res["error"] = f"{browsers} browsers did not connect within 60 s"
                    return res
                time.sleep(0.2)
            time.sleep(2.0)  # the pages have loaded and drawn
            mark()
            b_cpu = sum(_tree_cpu_s(t.pid) for t in tabs)
            time.sleep(seconds)
            mark()
            res["browser_cpu_percent_each"] = (
                100.0 * (sum(_tree_cpu_s(t.pid) for t in tabs) - b_cpu) / seconds / browsers
            )
            rss.append(_rss_mb(ep))
            stalled = stalled_client("127.0.0.1", port)  # and one that stops reading
            time.sleep(2.0)
            mark()
            time.sleep(seconds)
            mark()
            rss.append(_rss_mb(ep))
            stalled.close()
            for t in tabs:
                t.terminate()
            for t in tabs:
                t.wait(10)
            time.sleep(1.0)
            mark()
            time.sleep(seconds)
            mark()
            rss.append(_rss_mb(ep))
            request(ctl, {"cmd": "stop"})
            res["server_exit_code"] = proc.wait(30)
        finally:
            procs: list[subprocess.Popen[Any]] = [*tabs, proc]
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        _, recs = read_log(log)
    phases = [("without", 0, 1), ("with_browsers", 1, 2), ("with_stalled", 3, 4),
              ("without_after", 5, 6)]  # fmt: skip
    for name, a, b in phases:
        (ca, ta, _), (cb, tb, _) = marks[a], marks[b]
        ph = cycle_phase(recs, ca, cb)
        res[name] = {
            "cycles": ph["cycles"], "overruns": ph["overruns"],
            "wake_p99_us": ph["wake_latency_p99_us"], "exec_p99_us": ph["exec_p99_us"],
            "server_cpu_percent": 100.0 * (tb - ta) / seconds,
        }  # fmt: skip
    res["endpoint_rss_mb"] = dict(zip(("before", "with_browsers", "with_stalled", "after"), rss,
                                      strict=True))  # fmt: skip
    h0, h1 = marks[1][2], marks[2][2]
    sent = [c["sent"] for c in h1["per_client"]]
    sent0 = [c["sent"] for c in h0["per_client"]]
    nbytes = [c["bytes"] for c in h1["per_client"]]
    nbytes0 = [c["bytes"] for c in h0["per_client"]]
    if len(sent) == len(sent0) == browsers:
        res["messages_per_s"] = [(b - a) / seconds for a, b in zip(sent0, sent, strict=True)]
        res["bytes_per_s"] = [(b - a) / seconds for a, b in zip(nbytes0, nbytes, strict=True)]
    else:
        res["error"] = f"browsers reconnected during the phase ({len(sent0)} -> {len(sent)})"
    res["dropped"] = {"with_browsers": h1["dropped"], "with_stalled": marks[4][2]["dropped"]}
    without, with_ = res["without"], res["with_browsers"]
    base = min(without["wake_p99_us"] or 0.0, res["without_after"]["wake_p99_us"] or 0.0)
    res["ratio_p99"] = with_["wake_p99_us"] / without["wake_p99_us"] if without["wake_p99_us"] \
        else None  # fmt: skip
    res["ratio_p99_quieter_idle"] = with_["wake_p99_us"] / base if base else None
    quiet_cpu = min(without["server_cpu_percent"], res["without_after"]["server_cpu_percent"])
    res["cpu_percent_per_browser"] = (with_["server_cpu_percent"] - quiet_cpu) / browsers
    res["goals"] = {"ratio_p99_le_1_2": res["ratio_p99"] is not None and res["ratio_p99"] <= 1.2}
    return res
