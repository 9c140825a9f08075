"""Modbus/TCP benchmark: request latency under polling load, and what the load costs the cycle.

``bench-server run`` is started in a subprocess with a 50-register tag map (25 float32 plant
measurements at input registers 0..49) and Modbus on a free loopback port.  Three phases
of equal length, taken from the server's own timing log and counters:

* ``idle_before``: nobody connected;
* ``load``: ``clients`` connections, each reading the 50 registers (function 04) at
  ``rate_hz``, paced on absolute deadlines;
* ``idle_after``: nobody connected again.

``extra_overruns`` compares the load with the quieter of the two idle phases (host noise
comes and goes; one idle phase alone made the load look better or worse by chance).

Latency is timed per request in the client process from the ``write`` of the request to the
last byte of the response (raw asyncio streams, no client library in the path); a request
is counted late when its send slipped more than one period (the client itself fell behind).
"""

from __future__ import annotations

import asyncio
import itertools
import json
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_server.benchmarks.common import control as request
from bench_server.benchmarks.common import cpu_s, cycle_phase, free_port, paced_load, pct_ms

REGISTERS = 50


def tag_map(element_names: tuple[str, ...], shaft_names: tuple[str, ...]) -> str:
    """25 float32 plant measurements at input registers 0..49."""
    names = [f"shaft_speed_rad_s.{s}" for s in shaft_names]
    for kind in ("pressure_bar", "slip_rad_s", "element_torque_nm"):
        names += [f"{kind}.{e}" for e in element_names]
    names += ["loss_power_w", "sim_time_s", "w_in_rad_s", "w_out_rad_s"]
    names = names[: REGISTERS // 2]
    return "".join(
        f'[tags."{n}"]\ntable = "input"\naddress = {2 * i}\ntype = "float32"\n\n'
        for i, n in enumerate(names)
    )


async def _read_registers(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, k: int
) -> bool:
    """FC04 of the ``REGISTERS`` input registers; whether the answer matches the request."""
    tid = (k + 1) & 0xFFFF
    writer.write(struct.pack(">HHHBBHH", tid, 0, 6, 1, 4, 0, REGISTERS))
    resp = await reader.readexactly(9 + 2 * REGISTERS)
    rtid, _, _, _, fc, nbytes = struct.unpack(">HHHBBB", resp[:9])
    return bool(rtid == tid and fc == 4 and nbytes == 2 * REGISTERS)


def run(
    seconds: float = 30.0, clients: int = 10, rate_hz: float = 100.0, processes: str = "split"
) -> dict[str, Any]:
    """Idle phase, then the polling load; return latency and the cycle's cost of the load.

    :param processes: ``runtime.processes`` of the server (``split``: Modbus in the endpoint
        process; ``single``: on the cycle's loop).
    """
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.runtime.timing_log import read_log

    params = load_bench_params(load_config())
    port, control = free_port(), f"tcp://127.0.0.1:{free_port()}"
    res: dict[str, Any] = {
        "clients": clients,
        "registers": REGISTERS,
        "rate_hz": rate_hz,
        "processes": processes,
        "seconds_per_phase": seconds,
        "client": "raw asyncio streams, timed from write to the last response byte",
    }
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "map.toml").write_text(tag_map(params.train.element_names, params.train.shaft_names))
        (d / "bench.toml").write_text(
            f'[runtime]\nprocesses = "{processes}"\n'
            "[telemetry]\nenabled = false\n"
            f'[control]\nendpoint = "{control}"\n'
            "[socketcand]\nport = 0\n"
            f"[modbus]\nport = {port}\n"
            "[opcua]\nenabled = false\n"
            '[plc]\ntag_map_file = "map.toml"\n'
        )
        log = d / "t.bstl"
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench_server", "run", "--config", str(d / "bench.toml"),
             "--timing-log", str(log)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stderr is not None
        try:
            ready = False
            t_give_up = time.monotonic() + 60
            while time.monotonic() < t_give_up:
                line = proc.stderr.readline()
                if not line and proc.poll() is not None:
                    break
                if line.split()[1:2] == ["modbus"]:
                    ready = True
                    break
            if not ready:
                res["error"] = f"server did not start: {proc.stderr.read()[-2000:]}"
                return res
            time.sleep(1.0)  # past the start-up cycles
            cpu = [cpu_s(proc.pid)]
            c0 = request(control, {"cmd": "status"})["result"]["cycle"]
            time.sleep(seconds)
            c1 = request(control, {"cmd": "status"})["result"]["cycle"]
            cpu.append(cpu_s(proc.pid))
            load = asyncio.run(paced_load(port, clients, rate_hz, seconds, _read_registers))
            st = request(control, {"cmd": "status"})["result"]
            c2 = st["cycle"]
            cpu.append(cpu_s(proc.pid))
            res["modbus_counters"] = st["plc"]["fieldbus"]["ModbusEndpoint"]
            time.sleep(seconds)
            c3 = request(control, {"cmd": "status"})["result"]["cycle"]
            cpu.append(cpu_s(proc.pid))
            request(control, {"cmd": "stop"})
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        _, recs = read_log(log)
    lat = load["latency_s"]
    res["latency"] = pct_ms(lat)
    res["requests_per_s"] = len(lat) / seconds
    res["late_sends"] = load["late_sends"]
    res["bad_responses"] = load["bad_responses"]
    res["client_errors"] = load["errors"]
    res["idle_before"] = cycle_phase(recs, c0, c1)
    res["load"] = cycle_phase(recs, c1, c2)
    res["idle_after"] = cycle_phase(recs, c2, c3)
    for name, (a, b) in zip(
        ("idle_before", "load", "idle_after"), itertools.pairwise(cpu), strict=True
    ):
        res[name]["server_cpu_percent"] = 100.0 * (b - a) / seconds
    quiet = min(res["idle_before"]["overruns"], res["idle_after"]["overruns"])
    res["extra_overruns"] = res["load"]["overruns"] - quiet
    p99 = res["latency"]["p99_ms"]
    res["goal"] = {
        "p99_le_2ms": p99 is not None and p99 <= 2.0,
        "no_extra_overruns": res["extra_overruns"] <= 0,
    }
    return res


if __name__ == "__main__":  # pragma: no cover - manual use
    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else 30.0), indent=2))
