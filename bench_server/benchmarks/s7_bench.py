"""S7 benchmark: read latency of the bench's S7 server next to a plain python-snap7 server.

``bench-server run`` is started with the Modbus benchmark's tag map (25 REALs, DB2 = 100
bytes), S7 on a free loopback port; a plain ``snap7.Server`` with one 100-byte DB2 runs in a
process of its own.  Four phases of equal length, the cycle's figures from the server's own
timing log:

* ``idle_before``: nobody connected;
* ``plain``: ``clients`` connections poll the plain server (the bench runs, unloaded);
* ``bench``: the same clients poll the bench;
* ``idle_after``: nobody connected again.

Each client reads 64 bytes of DB2 (one read job, byte items) at ``rate_hz``, paced on
absolute deadlines, over raw asyncio streams (TPKT, COTP, S7 by hand: no client library in
the timing), from the write of the job to the last byte of its answer.  ``ratio_p99`` is the
bench's p99 over the plain server's.
"""

from __future__ import annotations

import asyncio
import itertools
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import cpu_s, cycle_phase, free_port, paced_load, pct_ms
from bench_server.benchmarks.modbus_bench import tag_map

BYTES = 64
COTP_CR = bytes.fromhex("0300001611e00000000100c0010ac1020100c2020101")
SETUP = bytes.fromhex("0300001902f08032010000000000080000f0000001000101e0")
PLAIN = """
import sys, time
import snap7
from snap7.type import SrvArea
s = snap7.Server(log=False)
s.register_area(SrvArea.DB, 2, bytearray(100))
s.start_to("127.0.0.1", int(sys.argv[1]))
print("ready", flush=True)
sys.stdin.read()
s.stop()
"""


def read_job(ref: int) -> bytes:
    """TPKT + COTP DT + an S7 read job of ``BYTES`` bytes from DB2.DBB0."""
    pdu = struct.pack(">BBHHHHBB", 0x32, 1, 0, ref, 14, 0, 0x04, 1)
    pdu += struct.pack(">BBBBHHB", 0x12, 0x0A, 0x10, 0x02, BYTES, 2, 0x84) + bytes(3)
    return struct.pack(">BBH", 3, 0, 7 + len(pdu)) + b"\x02\xf0\x80" + pdu


async def _answer(reader: asyncio.StreamReader) -> bytes:
    head = await reader.readexactly(4)
    return await reader.readexactly(struct.unpack(">H", head[2:])[0] - 4)


async def _handshake(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    for msg in (COTP_CR, SETUP):
        writer.write(msg)
        await _answer(reader)


async def _read_db2(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, k: int) -> bool:
    """One read job; whether it came back FF with ``BYTES`` bytes."""
    writer.write(read_job(k & 0xFFFF))
    ans = await _answer(reader)
    # 3 COTP + 12 header + 2 parameters + FF 04 <bits> + the data
    return ans[3 + 14] == 0xFF and len(ans) == 3 + 12 + 2 + 4 + BYTES


def _load(port: int, clients: int, rate_hz: float, seconds: float) -> dict[str, Any]:
    return asyncio.run(paced_load(port, clients, rate_hz, seconds, _read_db2, _handshake))


def _summary(load: dict[str, Any], seconds: float) -> dict[str, Any]:
    return {
        "latency": pct_ms(load["latency_s"]),
        "requests_per_s": len(load["latency_s"]) / seconds,
        "late_sends": load["late_sends"],
        "bad_responses": load["bad_responses"],
        "client_errors": load["errors"],
    }


def run(seconds: float = 30.0, clients: int = 10, rate_hz: float = 100.0) -> dict[str, Any]:
    """Idle, the plain server loaded, the bench loaded, idle; latency and the cycle's cost."""
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.runtime.timing_log import read_log

    params = load_bench_params(load_config())
    port, plain_port, ctl = free_port(), free_port(), f"tcp://127.0.0.1:{free_port()}"
    res: dict[str, Any] = {
        "clients": clients, "bytes": BYTES, "rate_hz": rate_hz, "seconds_per_phase": seconds,
        "client": "raw asyncio streams (TPKT/COTP/S7 by hand), write of the job to the last byte",
        "plain_server": "python-snap7 3.3.0 snap7.Server, one 100-byte DB2, its own process",
    }  # fmt: skip
    plain = subprocess.Popen(
        [sys.executable, "-c", PLAIN, str(plain_port)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "map.toml").write_text(tag_map(params.train.element_names, params.train.shaft_names))
        (d / "bench.toml").write_text(
            f'[telemetry]\nenabled = false\n[control]\nendpoint = "{ctl}"\n[socketcand]\n'
            f"port = 0\n[modbus]\nenabled = false\n[opcua]\nenabled = false\n[s7]\n"
            f'port = {port}\n[plc]\ntag_map_file = "map.toml"\n'
        )
        log = d / "t.bstl"
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(d / "bench.toml"),
             "--timing-log", str(log)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stderr is not None
        assert plain.stdout is not None
        try:
            seen = [""]
            while not seen[-1].startswith("bench-server: ready"):
                seen.append(proc.stderr.readline())
                if not seen[-1] and proc.poll() is not None:
                    res["error"] = f"server did not start: {''.join(seen)[-2000:]}"
                    return res
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep it drained
            if plain.stdout.readline().strip() != "ready":
                res["error"] = "the plain snap7 server did not start"
                return res
            time.sleep(1.0)  # past the start-up cycles
            cpu, cycles = [cpu_s(proc.pid)], [request(ctl, {"cmd": "status"})["result"]["cycle"]]

            def mark() -> None:
                cycles.append(request(ctl, {"cmd": "status"})["result"]["cycle"])
                cpu.append(cpu_s(proc.pid))

            time.sleep(seconds)
            mark()
            res["plain"] = _summary(_load(plain_port, clients, rate_hz, seconds), seconds)
            mark()
            res["bench"] = _summary(_load(port, clients, rate_hz, seconds), seconds)
            res["s7_counters"] = request(ctl, {"cmd": "status"})["result"]["plc"]["fieldbus"][
                "S7Endpoint"
            ]
            mark()
            time.sleep(seconds)
            mark()
            request(ctl, {"cmd": "stop"})
            proc.wait(30)
        finally:
            for p in (proc, plain):
                if p.poll() is None:
                    p.kill()
                    p.wait()
        _, recs = read_log(log)
    names = ("idle_before", "plain", "bench", "idle_after")
    for name, (a, b), (ca, cb) in zip(
        names, itertools.pairwise(cycles), itertools.pairwise(cpu), strict=True
    ):
        res[name] = res.get(name, {}) | {
            "cycle": cycle_phase(recs, a, b) | {"server_cpu_percent": 100.0 * (cb - ca) / seconds}
        }
    bench, plain_p99 = res["bench"]["latency"]["p99_ms"], res["plain"]["latency"]["p99_ms"]
    res["ratio_p99"] = bench / plain_p99 if bench is not None and plain_p99 else None
    quiet = min(res[n]["cycle"]["overruns"] for n in ("idle_before", "idle_after"))
    res["extra_overruns"] = res["bench"]["cycle"]["overruns"] - quiet
    res["cycle"] = {  # the cycle idle (the quieter idle phase) and with the bench polled
        "wake_p99_us": {"idle": min(res[n]["cycle"]["wake_latency_p99_us"] or 0.0
                                    for n in ("idle_before", "idle_after")),
                        "load": res["bench"]["cycle"]["wake_latency_p99_us"]},
        "overruns": {"idle": quiet, "load": res["bench"]["cycle"]["overruns"]},
    }  # fmt: skip
    res["goals"] = {
        "ratio_p99_le_1_5": res["ratio_p99"] is not None and res["ratio_p99"] <= 1.5,
        "no_extra_overruns": res["extra_overruns"] <= 0,
    }
    return res
