"""Real-time factor of the full bench plant in a shifting scenario (compiled kernel).

Scenario: output speed control at 100 rad/s, 40 N*m input torque, shifting 1 -> 9 -> 1
(single-swap where the shift matrix allows it, the next gear's elements applied 0.35 s
before the old ones are released) with ``hold_s`` per gear, repeated for ``seconds``.
The schedule is precomputed and the kernel runs it in one call (``BatchBench.run``), so
the figure is the plant's, not Python's per-cycle overhead; ``per_cycle_step_us`` gives the
cost of one ``FastBench.step`` call as the runtime will make it.
Batch mode runs ``batch`` independent benches (different input torques) in one call.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.hydraulics import valve_command_for
from bench_server.plant.kernel import BatchBench, FastBench
from bench_server.plant.ports import PlantInputs

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

ORDER = ("1", "2", "3", "4", "5", "6", "7", "8", "9", "8", "7", "6", "5", "4", "3", "2")


def schedule(params: BenchParams, seconds: float, hold_s: float = 0.7) -> NDArray[np.float64]:
    """Valve commands ``(cycles, elements)`` of the shifting scenario."""
    names = params.train.element_names
    on = valve_command_for(params.elements[0].actuator, 12.0)
    overlap = 0.35
    nc = round(seconds / params.cycle_s)
    cmd = np.zeros((nc, len(names)))
    for c in range(nc):
        t = c * params.cycle_s
        i = int(t // hold_s)
        gear = params.train.gears[ORDER[i % len(ORDER)]].elements
        nxt = params.train.gears[ORDER[(i + 1) % len(ORDER)]].elements
        active = set(gear) | (set(nxt) if t - i * hold_s > hold_s - overlap else set())
        cmd[c] = [on if n in active else 0.0 for n in names]
    return cmd


def run(
    params: BenchParams, seconds: float = 10.0, batch: int = 8, repeat: int = 3
) -> dict[str, Any]:
    """Time the scenario on one bench and on a batch; return a JSON-able dict."""
    if seconds <= 0.0 or batch < 1 or repeat < 1:
        raise BenchValueError("seconds, batch and repeat must be positive")
    cmd1 = schedule(params, seconds)
    nc = cmd1.shape[0]

    def once(n: int) -> float:
        bench = BatchBench(params, n)
        bench.reset("1", 100.0, 12.0)
        cmd = np.broadcast_to(cmd1, (n, *cmd1.shape)).copy()
        ones = np.ones((n, nc), dtype=bool)
        torque = np.linspace(20.0, 60.0, n).reshape(n, 1) * np.ones((n, nc))
        t0 = time.perf_counter()
        bench.run(cmd, ones, ones, torque, np.full((n, nc), 100.0), record=False)
        return time.perf_counter() - t0

    once(1)  # compile or load the cached kernel
    single = min(once(1) for _ in range(repeat))
    multi = min(once(batch) for _ in range(repeat))
    fast = FastBench(params)
    fast.reset("1", 100.0, 12.0)
    inp = PlantInputs(tuple(cmd1[0]), True, True, 40.0, 100.0)
    n_step = 2000
    t0 = time.perf_counter()
    for _ in range(n_step):
        fast.step(inp)
    per_step = (time.perf_counter() - t0) / n_step
    substeps = nc * params.substeps
    return {
        "seconds_simulated": nc * params.cycle_s,
        "h_s": params.h_s,
        "cycle_s": params.cycle_s,
        "real_time_factor": nc * params.cycle_s / single,
        "substeps_per_s": substeps / single,
        "batch": {
            "benches": batch,
            "bench_seconds_per_s": batch * nc * params.cycle_s / multi,
            "substeps_per_s": batch * substeps / multi,
        },
        "per_cycle_step_us": per_step * 1e6,
        "real_time_factor_per_cycle_step": params.cycle_s / per_step,
        "repeat": repeat,
    }
