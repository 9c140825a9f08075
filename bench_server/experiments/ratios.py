"""Table 2 of the paper: design, static and dynamic transmission ratio per gear.

Per gear, on the compiled plant (output machine in speed control, input machine in torque
control, the gear's three elements at ``hold_pressure_bar``):

* ``design``: the ratio computed from the structure;
* ``static_100`` / ``static_500``: ``R_T = w_in / w_out`` after ``settle_s`` at constant input
  torque and output speed 100 (500) rad/s; ``static_500`` is ``null`` where the input would
  exceed ``input_speed_limit_rad_s``.  As on a bench the input turns forward: in reverse the
  output speed is -100 (-500) rad/s (``output_speed_rad_s``, ``input_speed_rad_s``);
* ``dynamic_max_abs_dev``: the largest ``|R_T - design|`` while the input torque reverses
  from ``+torque_nm`` to ``-torque_nm`` within ``reversal_s`` (the paper's acoustic
  measurement) and for ``hold_after_s`` afterwards, at 100 rad/s.

With ``sensing`` (the ``[sensors]`` section) the same runs are also read as a bench reads
them, and each gear gets ``measured.encoder`` (the dynamometer encoders, what the PLC
serves) and ``measured.tcu`` (the transmission's input and output speed sensors, what the
TCU sends): the static ratios from the measured speeds, their deviation from design
(``static_100_dev``, ...), the tolerance the resolution allows
(``static_100_tolerance = |design| (q_in + q_out)``, ``q`` the relative quantum of each
signal at its speed) and ``dynamic_max_abs_dev`` from the measured speeds.  The result's
``resolution`` gives each signal's minimum detectable speed and relative quantum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.plant.hydraulics import valve_command_for
from bench_server.plant.kernel import BatchBench
from bench_server.plant.sensors import measure

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams
    from bench_server.plant.sensors import SensingParams, SensorParams


@dataclass(frozen=True, slots=True)
class RatioSetup:
    """Set-up of the ratio experiment."""

    torque_nm: float = 100.0
    hold_pressure_bar: float = 12.0
    settle_s: float = 2.0
    reversal_s: float = 0.05
    hold_after_s: float = 0.3
    input_speed_limit_rad_s: float = 700.0


def _schedule(
    bench: BatchBench, gear: str, cmd_ma: float, torque: NDArray[np.float64], w_out: float
) -> NDArray[np.float64]:
    p = bench.params
    els = p.train.gears[gear].elements
    nc = torque.shape[0]
    cmd = np.zeros((1, nc, bench.ne))
    for k, name in enumerate(bench.element_names):
        if name in els:
            cmd[0, :, k] = cmd_ma
    ones = np.ones((1, nc), dtype=bool)
    rec = bench.run(cmd, ones, ones, torque.reshape(1, nc), np.full((1, nc), w_out))
    assert rec is not None
    first: NDArray[np.float64] = rec[0]
    return first


def _pairs(sensing: SensingParams) -> dict[str, tuple[SensorParams, SensorParams]]:
    """Return the measured signal pairs (input, output) by name."""
    return {"encoder": (sensing.encoder, sensing.encoder), "tcu": sensing.tcu[:2]}


def _measured_static(
    sensing: SensingParams, rec: NDArray[np.float64], cycle: float, key: str, design: float
) -> dict[str, dict[str, float]]:
    """Per signal pair: the static ratio read at the end of ``rec``, its deviation, tolerance."""
    out: dict[str, dict[str, float]] = {}
    for name, (s_in, s_out) in _pairs(sensing).items():
        r = float(measure(s_in, rec[:, 0], cycle)[-1] / measure(s_out, rec[:, 1], cycle)[-1])
        tol = abs(design) * (s_in.quantum(rec[-1, 0]) + s_out.quantum(rec[-1, 1]))
        out[name] = {key: r, f"{key}_dev": r - design, f"{key}_tolerance": tol}
    return out


def _measured_dynamic(
    sensing: SensingParams, rec: NDArray[np.float64], cycle: float, n0: int, design: float
) -> dict[str, float]:
    """Per signal pair: the largest ``|R_T - design|`` of the measured speeds from cycle n0."""
    out: dict[str, float] = {}
    for name, (s_in, s_out) in _pairs(sensing).items():
        m_in, m_out = measure(s_in, rec[:, 0], cycle), measure(s_out, rec[:, 1], cycle)
        r_t = m_in[n0 - 1 :] / m_out[n0 - 1 :]
        out[name] = float(np.max(np.abs(r_t - design)))
    return out


def resolution(sensing: SensingParams, speeds_rad_s: tuple[float, ...]) -> dict[str, Any]:
    """Each measured signal's minimum speed and relative quantum at ``speeds_rad_s``."""
    sensors = {
        "encoder": sensing.encoder,
        "tcu_input": sensing.tcu[0],
        "tcu_output": sensing.tcu[1],
    }
    return {
        name: {
            "teeth": sp.teeth,
            "sample_period_s": sp.sample_period_s,
            "average_samples": sp.average_samples,
            "min_speed_rad_s": sp.min_speed_rad_s(),
            "relative_quantum": {f"{w:g}": sp.quantum(w) for w in speeds_rad_s},
        }
        for name, sp in sensors.items()
    }


def run(
    params: BenchParams, setup: RatioSetup | None = None, sensing: SensingParams | None = None
) -> tuple[dict[str, Any], dict[str, NDArray[np.float64]]]:
    """Run every gear; return the JSON result and the dynamic traces (R_T over time).

    :param sensing: also read every run through these sensors (``measured`` per gear).
    """
    s = setup or RatioSetup()
    cycle = params.cycle_s
    cmd_ma = valve_command_for(params.elements[0].actuator, s.hold_pressure_bar)
    n_settle = round(s.settle_s / cycle)
    n_rev = round(s.reversal_s / cycle)
    n_after = round(s.hold_after_s / cycle)
    gears: dict[str, Any] = {}
    traces: dict[str, NDArray[np.float64]] = {}
    bench = BatchBench(params, 1)
    for name, gear in params.train.gears.items():
        design = float(gear.ratio)
        # as on a bench: the input machine turns forward, so in reverse the output turns back
        sign = -1.0 if design < 0 else 1.0
        statics: dict[str, float | None] = {}
        measured: dict[str, dict[str, Any]] = {"encoder": {}, "tcu": {}}
        w_in_100 = None
        for speed in (100.0, 500.0):
            key = f"static_{int(speed)}"
            w_out = sign * speed
            if abs(design * w_out) > s.input_speed_limit_rad_s:
                statics[key] = None
                continue
            bench.reset(name, w_out, s.hold_pressure_bar)
            rec = _schedule(bench, name, cmd_ma, np.full(n_settle, s.torque_nm), w_out)
            statics[key] = float(rec[-1, 0] / rec[-1, 1])
            if sensing is not None:
                for sig, vals in _measured_static(sensing, rec, cycle, key, design).items():
                    measured[sig].update(vals)
            if speed == 100.0:
                w_in_100 = float(rec[-1, 0])
        bench.reset(name, sign * 100.0, s.hold_pressure_bar)
        ramp = np.linspace(s.torque_nm, -s.torque_nm, n_rev + 1)[1:]
        torque = np.concatenate(
            [np.full(n_settle, s.torque_nm), ramp, np.full(n_after, -s.torque_nm)]
        )
        rec = _schedule(bench, name, cmd_ma, torque, sign * 100.0)
        r_t = rec[n_settle:, 0] / rec[n_settle:, 1]
        traces[name] = r_t
        if sensing is not None:
            for sig, dev in _measured_dynamic(sensing, rec, cycle, n_settle, design).items():
                measured[sig]["dynamic_max_abs_dev"] = dev
        gears[name] = {
            "elements": list(gear.elements),
            "design": design,
            "output_speed_rad_s": sign * 100.0,
            "input_speed_rad_s": w_in_100,
            **statics,
            "dynamic_max_abs_dev": float(np.max(np.abs(r_t - design))),
            "static_matches_design_4_digits": all(
                v is None or f"{v:.4g}" == f"{design:.4g}" for v in statics.values()
            ),
        }
        if sensing is not None:
            gears[name]["measured"] = measured
    result = {
        "setup": {
            "torque_nm": s.torque_nm,
            "hold_pressure_bar": s.hold_pressure_bar,
            "settle_s": s.settle_s,
            "reversal_s": s.reversal_s,
            "hold_after_s": s.hold_after_s,
            "cycle_s": cycle,
            "h_s": params.h_s,
        },
        "gears": gears,
        "max_dynamic_abs_dev": max(g["dynamic_max_abs_dev"] for g in gears.values()),
    }
    if sensing is not None:
        result["resolution"] = resolution(sensing, (100.0, 500.0))
    return result, traces
