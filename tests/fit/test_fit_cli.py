"""``bench-server fit``: bad input refused with the file, the field and the reason (exit 2)."""

from __future__ import annotations

import subprocess
import sys
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
import tomli_w

from bench_server.cli import main
from bench_server.config.loader import load_config
from bench_server.config.plant import load_bench_params

if TYPE_CHECKING:
    from pathlib import Path

ELEMENTS = load_bench_params(load_config(None)).train.element_names


def write_csv(path: Path, rows: int = 200) -> None:
    t = 0.001 * np.arange(1, rows + 1)
    cols: dict[str, Any] = {
        "t_s": t,
        "input_torque_set_nm [N*m]": np.full(rows, 50.0),
        "output_speed_set_rad_s": np.full(rows, 100.0),
        "n_in [rpm]": 2200.0 + t,
        "pressures_bar.K81 [bar]": 12.0 - t,
    }
    for e in ELEMENTS:
        cols[f"valve_command_ma.{e} [mA]"] = np.full(rows, 750.0 if e == "K81" else 0.0)
    lines = [",".join(cols)] + [
        ",".join(repr(float(v[i])) for v in cols.values()) for i in range(rows)
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def spec(tmp_path: Path, **change: Any) -> Path:
    write_csv(tmp_path / "run.csv")
    rec = {
        "file": "run.csv",
        "residuals": ["w_in_rad_s", "pressures_bar.K81"],
        "channels": [{"signal": "w_in_rad_s", "channel": "n_in"}],
    }
    rec.update(change.pop("recording", {}))
    doc = {
        "recordings": [rec],
        "parameters": [{"path": "dynos.input.inertia_kg_m2", "lower": 0.1, "upper": 0.2}],
    }
    doc.update(change)
    path = tmp_path / "spec.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    return path


CASES = {
    "missing channel": (
        {"recording": {"residuals": ["w_in_rad_s", "pressures_bar.K27"]}},
        "run.csv: recordings[0].channels: no channel 'pressures_bar.K27' for pressures_bar.K27 "
        "(the file has: input_torque_set_nm, n_in, output_speed_set_rad_s, pressures_bar.K81,",
    ),
    "unit that does not convert": (
        {"recording": {"channels": [{"signal": "w_in_rad_s", "channel": "n_in", "unit": "kg"}]}},
        "run.csv: recordings[0].channels[0].unit: n_in: 'kg' does not convert to 'rad/s'",
    ),
    "not a unit": (
        {
            "recording": {
                "channels": [
                    {"signal": "w_in_rad_s", "channel": "n_in", "unit": "furlongs_per_fortnight"}
                ]
            }
        },
        "run.csv: recordings[0].channels[0].unit: n_in: not a unit:",
    ),
    "parameter that does not exist": (
        {"parameters": [{"path": "dynos.input.inertia", "lower": 0.1, "upper": 0.2}]},
        "spec.toml: parameters[0].path: dynos.input.inertia: dynos.input has no field 'inertia'",
    ),
    "element that does not exist": (
        {
            "parameters": [
                {"path": "friction_characteristic.elements.K99.mu[1]", "lower": 0.1, "upper": 0.2}
            ]
        },
        "spec.toml: parameters[0].path: 'K99' is not an element (",
    ),
    "bounds that exclude the given start": (
        {
            "parameters": [
                {"path": "dynos.input.inertia_kg_m2", "lower": 0.1, "upper": 0.2, "start": 0.5}
            ]
        },
        "spec.toml: parameters.0: start 0.5 is outside the bounds [0.1, 0.2]",
    ),
    "bounds that exclude the configuration's value": (
        {"parameters": [{"path": "dynos.input.inertia_kg_m2", "lower": 0.2, "upper": 0.3}]},
        "spec.toml: parameters[0].start: 0.15 (the configuration's value) is outside the "
        "bounds [0.2, 0.3]",
    ),
    "recording too short for the window": (
        {"recording": {"windows": [[0.05, 0.1], [0.1, 2.5]]}},
        "run.csv: recordings[0].windows[1]: [0.1, 2.5] s is not inside the recording "
        "(0.001 to 0.2 s)",
    ),
    "empty window": (
        {"recording": {"windows": [[0.1, 0.05]]}},
        "spec.toml: recordings.0.windows: window 0 [0.1, 0.05] is empty",
    ),
    "no such recording": (
        {"recording": {"file": "gone.mf4"}},
        "gone.mf4: recordings[0].file: no such file",
    ),
    "a channel map entry for no bench signal": (
        {"recording": {"channels": [{"signal": "w_inn_rad_s", "channel": "n_in"}]}},
        "run.csv: recordings[0].channels[0].signal: 'w_inn_rad_s' is no bench signal of a "
        "recording",
    ),
    "no such signal": (
        {"recording": {"residuals": ["w_inn_rad_s"]}},
        "spec.toml: recordings[0].residuals[0].signal: 'w_inn_rad_s' is not a plant signal",
    ),
    "a stage's unknown parameter": (
        {"solver": {"stages": [{"parameters": ["inertia"], "recordings": ["x"]}]}},
        "spec.toml: solver.stages[0].parameters[0]: 'inertia' is not one of "
        "dynos.input.inertia_kg_m2",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_refused_with_file_field_and_reason(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    change, message = CASES[case]
    path = spec(tmp_path, **change)
    assert main(["fit", str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("bench-server: "), err
    assert message in err, err


def test_the_command_exits_2_without_a_traceback(tmp_path: Path) -> None:
    path = spec(tmp_path, recording={"windows": [[0.0, 9.0]]})
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "fit", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().endswith(
        "windows[0]: [0, 9] s is not inside the recording (0.001 to 0.2 s)"
    ), p.stderr
    q = subprocess.run(
        [sys.executable, "-m", "bench_server", "fit"], capture_output=True, text=True, timeout=60
    )
    assert q.returncode == 2
    assert q.stderr.strip() == "bench-server: command line: SPEC: give a spec file, or --synthetic"


def test_a_channel_name_in_two_mf4_groups_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a user's file whose speed is logged in two groups (two rasters): which one is meant?
    from asammdf import MDF, Signal

    t = 0.001 * np.arange(1, 201)
    mdf = MDF(version="4.10")
    mdf.append([Signal(2200.0 + t, t, name="n_in", unit="rpm")])
    mdf.append([Signal(2200.0 + t[::2], t[::2], name="n_in", unit="rpm")])
    mdf.save(tmp_path / "run.mf4", overwrite=True)
    mdf.close()
    path = spec(tmp_path, recording={"file": "run.mf4"})
    assert main(["fit", str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("bench-server: "), err
    assert err.endswith(
        "run.mf4: recordings[0].channels: channel 'n_in' is in more than one group\n"
    )
