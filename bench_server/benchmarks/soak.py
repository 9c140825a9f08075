"""Soak benchmark: the server's memory over a long run under Modbus load, and its timing log.

``bench-server run`` is started in a subprocess (:func:`~.common.spawn_server`) with Modbus on a
free loopback port, a small timing log rotation (``max_bytes``, ``keep``) and telemetry off.
``clients`` pymodbus clients, one thread each, read ``registers`` input registers at
``rate_hz`` on absolute deadlines (latency percentiles of the last 100 000 requests).  Every
``sample_s`` the resident set size (``VmRSS`` in ``/proc/<pid>/status``) of the server and of
each of its descendant processes is sampled.

``slope_mb_per_min`` is the least-squares slope of the total RSS after the warm-up (the first
minute, or the first third of a shorter run).  ``timing_log`` lists the files on disk at the
end and their size; every record of the files kept is read back (:func:`read_logs`) to check
that the indexes are continuous.
"""

from __future__ import annotations

import collections
import contextlib
import json
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import numpy as np

from bench_server.benchmarks.common import control, free_port, spawn_server

TAGS = ("w_in_rad_s", "w_out_rad_s", "sim_time_s", "loss_power_w", "line_pressure_bar")


def rss_mb(pid: int) -> float:
    """Return the resident set size of process ``pid`` in MB (0 if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def descendants(pid: int) -> list[int]:
    """Return the ids of all processes below ``pid`` (children, their children, ...)."""
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            parent[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _config(d: Path, modbus: int, ctl: str, max_bytes: int, keep: int) -> Path:
    tags = "".join(
        f'[tags."{n}"]\ntable = "input"\naddress = {2 * i}\ntype = "float32"\n\n'
        for i, n in enumerate(TAGS)
    )
    (d / "map.toml").write_text(tags)
    cfg = d / "bench.toml"
    cfg.write_text(
        f"[runtime]\ntiming_log_max_bytes = {max_bytes}\ntiming_log_keep = {keep}\n"
        f'[telemetry]\nenabled = false\n[control]\nendpoint = "{ctl}"\n'
        f"[socketcand]\nport = 0\n[modbus]\nport = {modbus}\n[opcua]\nenabled = false\n"
        '[plc]\ntag_map_file = "map.toml"\n'
    )
    return cfg


def _poll(
    port: int, registers: int, rate_hz: float, stop: threading.Event, out: dict[str, Any]
) -> None:
    from pymodbus.client import ModbusTcpClient

    client = ModbusTcpClient("127.0.0.1", port=port, timeout=2.0, retries=0)
    if not client.connect():  # type: ignore[no-untyped-call]
        out["errors"] += 1
        return
    period, t_next = 1.0 / rate_hz, time.monotonic()
    try:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                rr = client.read_input_registers(0, count=registers)
                ok = not rr.isError() and len(rr.registers) == registers
            except Exception:  # counted; the soak goes on
                ok = False
            out["latency_s"].append(time.monotonic() - t0)
            out["requests"] += 1
            out["errors"] += 0 if ok else 1
            t_next += period
            stop.wait(max(0.0, t_next - time.monotonic()))
    finally:
        client.close()  # type: ignore[no-untyped-call]


def slope_mb_per_min(samples: list[dict[str, float]], warmup_s: float) -> float | None:
    """Return the least-squares slope of ``total_mb`` over ``t_s`` after ``warmup_s``."""
    pts = [(s["t_s"], s["total_mb"]) for s in samples if s["t_s"] >= warmup_s]
    if len(pts) < 2:
        return None
    t, m = np.array(pts).T
    return float(np.polyfit(t / 60.0, m, 1)[0])


def _files(log: Path) -> dict[str, Any]:
    from bench_server.runtime.timing_log import read_logs

    files = sorted(p for p in log.parent.iterdir() if p.name.startswith(log.name))
    out: dict[str, Any] = {
        "files": {p.name: p.stat().st_size for p in files},
        "bytes": sum(p.stat().st_size for p in files if not p.name.endswith((".json", ".jsonl"))),
    }
    _, recs = read_logs(log)
    idx = recs["index"]
    out["records_on_disk"] = int(idx.size)
    out["indexes_continuous"] = bool(idx.size == 0 or np.all(np.diff(idx) > 0))
    out["first_index_on_disk"] = int(idx[0]) if idx.size else None
    return out


def run(
    minutes: float = 10.0,
    clients: int = 5,
    rate_hz: float = 100.0,
    registers: int = 10,
    max_bytes: int = 2 * 1024 * 1024,
    keep: int = 2,
    sample_s: float = 5.0,
) -> dict[str, Any]:
    """Run the server under Modbus polling for ``minutes``; return RSS samples and slope."""
    seconds = minutes * 60.0
    res: dict[str, Any] = {
        "minutes": minutes, "clients": clients, "rate_hz": rate_hz, "registers": registers,
        "timing_log_max_bytes": max_bytes, "timing_log_keep": keep, "sample_s": sample_s,
    }  # fmt: skip
    with TemporaryDirectory() as tmp:
        d = Path(tmp)
        port, ctl = free_port(), f"tcp://127.0.0.1:{free_port()}"
        log = d / "timing.bstl"
        cfg = _config(d, port, ctl, max_bytes, keep)
        proc = spawn_server("--config", str(cfg), "--timing-log", str(log))
        drain = [
            threading.Thread(target=stream.read, daemon=True)
            for stream in (proc.stdout, proc.stderr)
            if stream is not None
        ]  # the pipes must not fill up during a long run
        for th in drain:
            th.start()
        stop = threading.Event()
        # the last 100 000 request latencies: bounded, as the server's memory should be
        latency: collections.deque[float] = collections.deque(maxlen=100_000)
        load: dict[str, Any] = {"requests": 0, "errors": 0, "latency_s": latency}
        pollers = [
            threading.Thread(target=_poll, args=(port, registers, rate_hz, stop, load), daemon=True)
            for _ in range(clients)
        ]
        samples: list[dict[str, float]] = []
        try:
            if proc.poll() is not None:
                res["error"] = f"server exited with {proc.returncode} before it was ready"
                return res
            for th in pollers:
                th.start()
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) <= seconds and proc.poll() is None:
                kids = {c: rss_mb(c) for c in descendants(proc.pid)}
                server = rss_mb(proc.pid)
                samples.append({
                    "t_s": round(t, 2), "server_mb": round(server, 2),
                    "children_mb": round(sum(kids.values()), 2),
                    "total_mb": round(server + sum(kids.values()), 2),
                    "children": len(kids),
                })  # fmt: skip
                time.sleep(max(0.0, t0 + len(samples) * sample_s - time.monotonic()))
            stop.set()
            for th in pollers:
                th.join(10)
            with contextlib.suppress(Exception):
                control(ctl, {"cmd": "stop"})
            proc.wait(60)
        finally:
            stop.set()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        res["server_exit_code"] = proc.returncode
        res["timing_log"] = _files(log)
        with contextlib.suppress(OSError, ValueError):
            s = json.loads(Path(f"{log}.summary.json").read_text())
            res["server"] = {k: s.get(k) for k in ("cycles", "overruns", "skipped", "error")}
            res["server"]["latency_p99_us"] = s["latency"]["p99_us"]
    lat = np.asarray(latency) * 1e3
    res["modbus"] = {
        "requests": load["requests"], "errors": load["errors"],
        "requests_per_s": load["requests"] / seconds,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
    }  # fmt: skip
    warmup = min(60.0, seconds / 3.0)
    res["warmup_s"] = warmup
    res["rss_mb"] = samples
    res["slope_mb_per_min"] = slope_mb_per_min(samples, warmup)
    if samples:
        res["rss_first_mb"], res["rss_last_mb"] = samples[0]["total_mb"], samples[-1]["total_mb"]
    return res
