"""Microseconds per ``CanMatrix.due()`` call: precompiled packers vs cantools ``encode``.

The default configuration's matrix is built twice, once left with its precompiled packers
(:mod:`bench_server.io.can_pack`) and once switched to cantools (``use_cantools``).  Each run
calls ``due()`` ``cycles`` times at 10 ms steps, so every call sends the three 10 ms status
frames and every tenth also ``TCU_Status``, E2E protection included; the values are a varying
set of TCU status values.  The runs of the two alternate, so that both see the same load of
the machine; the median over ``repeat`` runs is reported, per call and per frame, together
with the frames of both paths compared byte for byte, and per message the packing alone
(compiled, cantools) and the E2E protection alone.
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from functools import partial
from typing import TYPE_CHECKING, Any

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from bench_server.config.station import build_matrix

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.io.can_matrix import CanMatrix

PERIOD_S = 0.010


def _values(matrix: CanMatrix, k: int) -> dict[str, float]:
    """Return TCU values of cycle ``k``: every mapped name, varying, some out of range."""
    return {name: ((k * 37 + i * 11) % 200 - 20) * 0.731 for i, name in enumerate(matrix.tx_map)}


def _once(matrix: CanMatrix, inputs: list[dict[str, float]], t_base: float) -> tuple[float, int]:
    """Return the ns per ``due()`` call of one run from ``t_base`` and the frames it sent."""
    frames = 0
    t0 = time.perf_counter_ns()
    for k, vals in enumerate(inputs):
        frames += len(matrix.due(t_base + k * PERIOD_S, vals.__getitem__))
    return (time.perf_counter_ns() - t0) / len(inputs), frames


def _time(
    old: CanMatrix, new: CanMatrix, inputs: list[dict[str, float]], repeat: int
) -> tuple[float, float, int]:
    """Return the median ns per call of ``old`` and ``new``, runs interleaved, and the frames."""
    runs_old, runs_new, frames = [], [], 0
    for r in range(repeat + 1):  # the first pair of runs is a warm-up
        t_base = r * len(inputs) * PERIOD_S
        ns_old, frames = _once(old, inputs, t_base)
        ns_new, _ = _once(new, inputs, t_base)
        if r:
            runs_old.append(ns_old)
            runs_new.append(ns_new)
    return statistics.median(runs_old), statistics.median(runs_new), frames


def _per_frame(new: CanMatrix, old: CanMatrix, n: int, repeat: int) -> dict[str, Any]:
    """Return µs per frame of each message: compiled and cantools packing, E2E protection."""
    out: dict[str, Any] = {}
    get = _values(new, 3).__getitem__
    for name, fast in new.packers.items():
        msg = new.db.get_message_by_name(name)
        e2e = new.e2e(msg)
        payload = fast.pack(get, 3)
        jobs: dict[str, Callable[[], object]] = {
            "compiled": partial(fast.pack, get, 3),
            "cantools": partial(old.packers[name].pack, get, 3),
            "protect": partial(e2e.protect, payload, msg.frame_id),
        }
        out[name] = {k: round(_median_ns(job, n, repeat) / 1e3, 2) for k, job in jobs.items()}
    return out


def _median_ns(job: Callable[[], object], n: int, repeat: int) -> float:
    """Return the median ns of one ``job()`` call over ``repeat`` runs of ``n`` calls."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            job()
        runs.append((time.perf_counter_ns() - t0) / n)
    return statistics.median(runs)


def run(cycles: int = 2000, repeat: int = 7) -> dict[str, Any]:
    """Time ``due()`` of the default configuration with both encoders; return the figures."""
    cfg = load_config(None)
    params = load_bench_params(cfg)
    new, old = build_matrix(cfg, params, None), build_matrix(cfg, params, None)
    old.use_cantools()
    inputs = [_values(new, k) for k in range(cycles)]
    same = all(
        new.due(k * PERIOD_S, v.__getitem__) == old.due(k * PERIOD_S, v.__getitem__)
        for k, v in enumerate(inputs)
    )
    new, old = build_matrix(cfg, params, None), build_matrix(cfg, params, None)  # fresh grids
    old.use_cantools()
    ns_old, ns_new, frames = _time(old, new, inputs, repeat)
    per_call = frames / cycles
    return {
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "cycles": cycles,
        "repeat": repeat,
        "frames_per_call": round(per_call, 2),
        "compiled": {name: p.compiled for name, p in new.packers.items()},
        "identical_frames": same,
        "due_us": {"cantools": round(ns_old / 1e3, 2), "compiled": round(ns_new / 1e3, 2)},
        "per_frame_us": {
            "cantools": round(ns_old / 1e3 / per_call, 2),
            "compiled": round(ns_new / 1e3 / per_call, 2),
        },
        "speed_up": round(ns_old / ns_new, 2),
        "per_message_us": _per_frame(new, old, cycles, repeat),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
