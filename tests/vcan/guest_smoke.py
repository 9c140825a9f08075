"""Smoke test on a real socketcan vcan0 (inside the vcan-vm guest, or natively where vcan exists).

Run as ``python tests/vcan/guest_smoke.py [CHANNEL]``; prints one JSON line and exits 0 only if
every check passed, the reference automation's among them.  The automation writes its verdicts
to ``.vcan-vm/automation.json`` and ``.vcan-vm/automation.xml`` (JUnit) in the project, which
the guest shares with the host, so the test reads the automation's own report.  No timing
assertions: under TCG Python is 20-40x slower.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import isotp
import udsoncan
import zmq
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

CHANNEL = sys.argv[1] if len(sys.argv) > 1 else "vcan0"
CONTROL = "tcp://127.0.0.1:5587"
MASK = 0x5A3C96E1
REPORTS = Path(__file__).resolve().parents[2] / ".vcan-vm"
AUTOMATION_JSON = REPORTS / "automation.json"
AUTOMATION_JUNIT = REPORTS / "automation.xml"


def control(cmd: dict, timeout_ms: int = 5000, tries: int = 1) -> dict:
    """One control request; under TCG the guest can be slow, so callers may retry."""
    for attempt in range(tries):
        req = zmq.Context.instance().socket(zmq.REQ)
        req.setsockopt(zmq.LINGER, 0)
        req.setsockopt(zmq.RCVTIMEO, timeout_ms)
        req.connect(CONTROL)
        try:
            req.send_json(cmd)
            return req.recv_json()
        except zmq.Again:
            if attempt == tries - 1:
                raise
        finally:
            req.close(0)
    raise AssertionError("unreachable")


def _row(st: dict) -> dict:
    """The part of a ``status`` reply that says what the bench was doing (for diagnosis)."""
    tcu, plc, inp, can_st = st["tcu"], st["plc"], st["inputs"], st.get("can") or {}
    return {
        "sim_s": round(st["sim_time_s"], 3),
        "cycles": st["executed_cycles"],
        "skipped": st["skipped"],
        "plc": f"{plc['mode']}/{plc['fault']}",
        "timed_out": tcu["command_timed_out"],
        "gear": tcu["gear"],
        "p_cmd": {k: round(v, 2) for k, v in inp["pressure_command_bar"].items() if v},
        "torque_in": round(inp["input_torque_nm"], 1),
        "w_in": round(st["w_in_rad_s"], 2),
        "w_out": round(st["w_out_rad_s"], 2),
        "can_rx": can_st.get("rx"),
        "rx_overflow": can_st.get("rx_overflow"),
        "matrix": {k: v for k, v in (can_st.get("matrix") or {}).items() if v},
    }


def _monitor(rows: list[dict], stop: threading.Event, every_s: float = 3.0) -> None:
    """Sample the server's status while the automation runs (what the TCU and PLC did)."""
    t0 = time.monotonic()
    while not stop.wait(every_s):
        try:
            row = _row(control({"cmd": "status"}, 20_000)["result"])
        except Exception as err:  # a slow answer is no failure of the smoke test
            row = {"error": f"{type(err).__name__}: {err}"}
        rows.append({"wall_s": round(time.monotonic() - t0, 1), **row})


def main() -> int:
    results: dict = {"channel": CHANNEL}
    env = {**os.environ}
    # only the endpoints this smoke test uses: on one TCG vCPU every other one lengthens the
    # endpoint process's start (a CI run passed its 60 s) and takes time from the cycle
    server = subprocess.Popen(
        [sys.executable, "-m", "bench_server", "run", "--can-interface", "socketcan",
         "--can-channel", CHANNEL, "--timing-log", "/tmp/vcan-smoke.bstl", "--control", CONTROL,
         "--telemetry", "tcp://127.0.0.1:*", "--socketcand-port", "0", "--modbus-port", "5020",
         "--no-opcua", "--no-s7", "--no-hmi", "--no-doip"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ok = False
    try:
        for _ in range(600):  # the server starts slowly under TCG
            try:
                if control({"cmd": "status"}).get("ok"):
                    break
            except zmq.Again:
                pass
            if server.poll() is not None:
                break
            time.sleep(0.5)
        # the reference automation (a shorter plan) over socketcan vcan0 and Modbus/TCP
        REPORTS.mkdir(exist_ok=True)
        for stale in (AUTOMATION_JSON, AUTOMATION_JUNIT):
            stale.unlink(missing_ok=True)
        rows: list[dict] = []
        stop = threading.Event()
        monitor = threading.Thread(target=_monitor, args=(rows, stop), daemon=True)
        monitor.start()
        try:
            auto = subprocess.run(
                [sys.executable, "-m", "automation", "run", "automation/plans/guest.toml",
                 "--can-channel", CHANNEL, "--json", str(AUTOMATION_JSON),
                 "--junit", str(AUTOMATION_JUNIT)],
                capture_output=True, text=True, timeout=900,
            )  # fmt: skip
        finally:
            stop.set()
            monitor.join(30)
        results["status_during_automation"] = rows
        results["automation_exit"] = auto.returncode
        results["automation"] = auto.stdout.strip().splitlines()[-6:]
        if auto.returncode != 0:
            results["automation_stderr"] = auto.stderr[-2000:]
        verdict = json.loads(AUTOMATION_JSON.read_text()) if AUTOMATION_JSON.exists() else {}
        results["automation_passed"] = verdict.get("passed")
        # UDS with udsoncan over can-isotp on the real kernel
        bus = can.Bus(interface="socketcan", channel=CHANNEL)
        notifier = can.Notifier(bus, [])
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E1, rxid=0x7E9)
        stack = isotp.NotifierBasedCanStack(
            bus, notifier, address=addr, params={"blocking_send": True}
        )
        cfg = dict(udsoncan.configs.default_client_config)
        cfg["data_identifiers"] = {0xF190: udsoncan.AsciiCodec(17)}
        cfg["input_output"] = {0x0201: ">H"}
        # generous: on a loaded 2-core host the TCG guest answered a request after more than 10 s
        cfg["p2_timeout"] = 60.0
        cfg["p2_star_timeout"] = 120.0
        cfg["request_timeout"] = 180.0
        cfg["use_server_timing"] = False  # the server announces P2 = 50 ms; TCG cannot keep it
        cfg["security_algo"] = lambda level, seed, params: (
            int.from_bytes(seed, "big") ^ MASK
        ).to_bytes(4, "big")
        with Client(PythonIsoTpConnection(stack), config=cfg) as client:
            results["vin"] = client.read_data_by_identifier(0xF190).service_data.values[0xF190]
            client.change_session(3)
            client.unlock_security_access(1)
            results["io"] = (
                client.io_control(0x0201, control_param=3, values=[3000]).get_payload().hex()
            )
            client.change_session(1)  # ends the override
        notifier.stop()
        bus.shutdown()
        # can-utils through the kernel: a command frame in, status frames out
        dump = subprocess.Popen(["candump", "-n", "3", "-T", "60000", f"{CHANNEL},181:7FF"],
                                stdout=subprocess.PIPE, text=True)  # fmt: skip
        time.sleep(1.0)
        # EOL_Cmd_A (B05, B06 at 12 bar, alive 1) with its CRC-8 checksum
        subprocess.run(["cansend", CHANNEL, "201#00004BB0140001FD"], check=True)
        out, _ = dump.communicate(timeout=90)
        results["candump_181_frames"] = sum(1 for line in out.splitlines() if " 181 " in line)
        time.sleep(2.0)
        st = control({"cmd": "status"}, 30_000, 3)["result"]
        results["matrix"] = st["can"]["matrix"]
        control({"cmd": "stop"}, 30_000, 3)
        server.wait(120)
        results["server_exit"] = server.returncode
        ok = (
            results["automation_exit"] == 0
            and results["automation_passed"] is True
            and results["vin"] == "WDD2050001A000001"
            and results["io"].startswith("6f020103")
            and results["candump_181_frames"] == 3
            and results["matrix"]["rx_ok"] >= 1
            and results["server_exit"] == 0
        )
    except Exception as err:
        results["error"] = f"{type(err).__name__}: {err}"
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(30)
        if server.stderr is not None and not ok:
            results["server_stderr"] = server.stderr.read()[-2000:]
    print("VCAN-SMOKE " + json.dumps(results), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
