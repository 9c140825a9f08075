"""Replay: a recording's commands through the plant reproduce its outputs, bit for bit.

A recording without noise, made with the start values, is matched exactly by the replay at
the start values: the inputs, their alignment with the outputs, the start state and the
signals are all right.  From MF4 (the station's own run and ``bench-server run --record``)
and from CSV in other units.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from typing import TYPE_CHECKING

import numpy as np
import tomli_w

from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params
from bench_server.fit import synthetic
from bench_server.fit.problem import build, simulate
from bench_server.fit.spec import FitSpec
from bench_server.io.recorder import Recorder, input_channels, record_channels

if TYPE_CHECKING:
    from pathlib import Path

RESIDUALS = [
    "w_in_rad_s",
    "w_out_rad_s",
    "t_in_nm",
    "t_out_nm",
    "pressures_bar.K27",
    "pressures_bar.K81",
]
PARAM = [{"path": "dynos.input.inertia_kg_m2", "lower": 0.1, "upper": 0.2}]


def spec_file(folder: Path, recording: dict) -> Path:
    path = folder / "spec.toml"
    doc = {"recordings": [recording], "parameters": PARAM}
    FitSpec.model_validate(doc)
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    return path


def exact(spec: Path) -> None:
    from bench_server.fit.spec import load_spec

    problem = build(load_spec(spec), spec)
    sims = simulate(problem, problem.start[None, :])[0]
    for d, s in zip(problem.data, sims, strict=True):
        assert s.shape == d.measured.shape
        assert d.t.size > 1000
        np.testing.assert_array_equal(s, d.measured)
    r = problem.residuals(sims)
    assert r.size == sum(d.t.size * len(d.signals) for d in problem.data)
    assert not r.any()


def shift_recording(tmp_path: Path) -> tuple[list[tuple[str, str]], np.ndarray, np.ndarray]:
    cfg = load_config(None)
    params = load_bench_params(cfg)
    t, rows, result = synthetic.shift_run(cfg, params)
    assert result["synchronised"], result
    els = params.train.element_names
    channels = record_channels(synthetic.MEASURED, els, params.train.shaft_names) + input_channels(
        els
    )
    return channels, t, rows


def test_the_station_s_own_run_replays_exactly_from_mf4(tmp_path: Path) -> None:
    channels, t, rows = shift_recording(tmp_path)
    rec = Recorder(tmp_path / "run", channels, can_log=False)
    for ti, row in zip(t, rows, strict=True):
        rec.sample(float(ti), row.tolist())
    rec.close()
    exact(spec_file(tmp_path, {"file": "run/plant.mf4", "residuals": RESIDUALS}))


def test_a_csv_in_other_units_with_a_channel_map_replays_exactly(tmp_path: Path) -> None:
    channels, t, rows = shift_recording(tmp_path)
    names = [n for n, _ in channels]
    i_w, i_k27 = names.index("w_in_rad_s"), names.index("pressures_bar.K27")
    with (tmp_path / "run.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        heads = [f"{n} [{u}]" if u else n for n, u in channels]
        heads[i_w], heads[i_k27] = "n_in [rpm]", "p_K27"
        w.writerow(["time [ms]", *heads])
        for ti, row in zip(t, rows, strict=True):
            out = row.copy()
            out[i_w] = row[i_w] * 60.0 / (2.0 * np.pi)
            out[i_k27] = row[i_k27] * 100.0  # kPa, given in the channel map
            w.writerow([repr(float(ti) * 1000.0), *(repr(float(v)) for v in out)])
    maps = [
        {"signal": "w_in_rad_s", "channel": "n_in"},
        {"signal": "pressures_bar.K27", "channel": "p_K27", "unit": "kPa"},
    ]
    spec = spec_file(
        tmp_path,
        {"file": "run.csv", "time_channel": "time", "channels": maps, "residuals": RESIDUALS},
    )
    from bench_server.fit.spec import load_spec

    problem = build(load_spec(spec), spec)
    sims = simulate(problem, problem.start[None, :])[0]
    np.testing.assert_allclose(sims[0], problem.data[0].measured, rtol=1e-12, atol=1e-9)


def test_a_served_run_s_plant_mf4_replays_exactly(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "bench_server",
            "run",
            "--duration",
            "2",
            "--record",
            str(out),
            "--no-opcua",
            "--no-hmi",
            "--modbus-port",
            "0",
            "--control",
            "tcp://127.0.0.1:*",
            "--telemetry",
            "tcp://127.0.0.1:*",
            "--timing-log",
            str(tmp_path / "t.bstl"),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    steady = [{"signal": r, "scale": 1.0} for r in RESIDUALS]  # the [start] state: flat
    exact(spec_file(tmp_path, {"file": "rec/plant.mf4", "residuals": steady}))
