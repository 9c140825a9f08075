"""A stalled server catches up: no skipped cycles, and the TCU keeps its CAN command.

When the process stalls (a host stall, here a plant step that sleeps 60 ms), the late cycles
run back to back. Each catching-up cycle takes only the CAN frames that had arrived by its own
next deadline, so the command frames the automation kept sending during the stall reach the
cycles of their simulated time: the TCU's 30 ms command timeout must not fire.
"""

from __future__ import annotations

import threading
import time
import uuid
from typing import TYPE_CHECKING

import can

from bench_server.app import run_server
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix
from bench_server.io.can_frames import split_due
from bench_server.io.can_matrix import encode_command
from bench_server.plant.kernel import FastBench

if TYPE_CHECKING:
    from pathlib import Path

    from bench_server.plant.ports import PlantInputs, PlantOutputs

STALL_S = 0.06
COMMAND_PERIOD_S = 0.01


def test_split_due_keeps_later_frames_for_their_cycle() -> None:
    def at(ts: float) -> can.Message:
        return can.Message(arbitration_id=0x200, data=b"", timestamp=ts)

    frames = [at(9.0), at(10.0), at(10.0005), at(0.0), at(12.0), at(9.5)]
    now, later = split_due(frames, 10.0)
    assert [m.timestamp for m in now] == [9.0, 10.0, 0.0, 12.0, 9.5]  # 0: unstamped, 12: >1 s
    assert [m.timestamp for m in later] == [10.0005]
    assert split_due(frames, None) == (frames, [])


def test_a_stall_is_caught_up_and_the_tcu_keeps_its_command(tmp_path: Path) -> None:
    channel = f"stall-{uuid.uuid4().hex}"
    off = {
        k: (False, "t")
        for k in ("telemetry.enabled", "control.enabled", "modbus.enabled", "opcua.enabled",
                  "socketcand.enabled")
    }  # fmt: skip
    cfg = load_config(None, {"can.channel": (channel, "t"), **off})
    params = load_bench_params(cfg)
    matrix = build_matrix(cfg, params, None)
    engaged = params.train.gears["3"].elements
    pressures = {f"PCmd_{e}": 12.0 if e in engaged else 0.0 for e in params.train.element_names}
    messages = {
        name: {s.name: pressures[s.name] for s in matrix.db.get_message_by_name(name).signals
               if s.name in pressures}
        for name in ("EOL_Cmd_A", "EOL_Cmd_B")
    }  # fmt: skip
    messages["EOL_Cmd_A"]["EolModeReq"] = 1
    messages["EOL_Cmd_B"]["PumpEnable"] = 1
    done = threading.Event()

    def automation() -> None:  # sends the command frames every 10 ms, whatever the server does
        bus = can.Bus(interface="virtual", channel=channel)
        n = 0
        try:
            while not done.is_set():
                for name, values in messages.items():
                    fid = matrix.db.get_message_by_name(name).frame_id
                    data = encode_command(matrix, name, values, n)
                    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                n += 1
                time.sleep(COMMAND_PERIOD_S)
        finally:
            bus.shutdown()

    seen: list[tuple[float, float]] = []  # (simulated time, largest valve command)

    class Stalling(FastBench):
        stalled = False

        def step(self, inputs: PlantInputs) -> PlantOutputs:
            out = super().step(inputs)
            seen.append((out.t_s, max(inputs.valve_command_ma)))
            if out.t_s > 0.5 and not self.stalled:
                self.stalled = True
                time.sleep(STALL_S)  # the process stalls: the deadlines pass
            return out

    sender = threading.Thread(target=automation, daemon=True)
    sender.start()
    try:
        result = run_server(cfg, params, str(tmp_path / "t.bstl"), 1.2, plant=Stalling(params))
    finally:
        done.set()
        sender.join(5)
    assert result.exit_code == 0, result.error
    assert result.summary["overruns"] >= 1  # the stall happened
    assert result.summary["skipped"] == 0  # and was caught up
    assert result.summary["cycles"] == 1200
    after_first_command = [v for t, v in seen if t > 0.1]
    assert min(after_first_command) > 0.0  # never the safe state's zero commands
