"""The tag map file: shipped defaults load; bad maps are refused with the tag named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench_server.config.plc import DEFAULT_TAG_MAP, load_tag_map
from bench_server.core.errors import ConfigError
from bench_server.core.image import ProcessImage, Table
from bench_server.plc.program import PlcInputs

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_map_equals_the_built_in_one_and_loads() -> None:
    assert (ROOT / "configs" / "plc_modbus.toml").read_bytes() == DEFAULT_TAG_MAP.read_bytes()
    tags = {t.name: t for t in load_tag_map()}
    # every PLC command is a writable tag, every actual value a read-only one
    for field in PlcInputs.__dataclass_fields__:
        assert tags[field].writable, field
    for name in ("w_in_rad_s", "w_out_rad_s", "status_word", "fault_code", "mode"):
        assert not tags[name].writable
    assert tags["output_speed_set_rad_s"].maximum == 600.0
    ProcessImage(list(tags.values()))  # no overlaps


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "map.toml"
    p.write_text(text, encoding="utf-8")
    return p


H = '[tags.a]\ntable = "holding"\naddress = '
BAD = [
    (H + '0\ntype = "bool"\n', "tags.a", "does not fit"),
    (
        '[tags.a]\ntable = "input"\naddress = 0\ntype = "int16"\nwritable = true\n',
        "tags.a",
        "read-only",
    ),
    (
        H + '0\ntype = "float32"\n[tags.b]\ntable = "holding"\naddress = 1\ntype = "int16"\n',
        "tags",
        "overlap",
    ),
    ('[tags.a]\ntable = "register"\naddress = 0\ntype = "int16"\n', "tags.a.table", "Input should"),
    (H + '-1\ntype = "int16"\n', "tags.a.address", "greater than"),
]


@pytest.mark.parametrize(("text", "field", "reason"), BAD)
def test_bad_maps_are_refused(tmp_path: Path, text: str, field: str, reason: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_tag_map(path)
    assert info.value.source == str(path)
    assert info.value.field == field
    assert reason in info.value.reason


def test_image_of_the_default_map_serves_the_right_tables() -> None:
    img = ProcessImage(load_tag_map())
    img.publish("w_out_rad_s", 100.0)
    assert img.read(Table.INPUT, 2, 2) == list(img.tags["w_out_rad_s"].encode(100.0))


@pytest.mark.slow_uncompiled  # a CLI subprocess per case
@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('[tags.bogus]\ntable = "input"\naddress = 0\ntype = "uint16"\n', "not a PLC command"),
        ('[tags.mode]\ntable = "holding"\naddress = 0\ntype = "uint16"\nwritable = true\n',
         "an actual value cannot be writable"),
        ('[tags."pressure_bar.X9"]\ntable = "input"\naddress = 0\ntype = "float32"\n',
         "pressure_bar.<element>"),
    ],
)  # fmt: skip
def test_the_server_refuses_names_the_plc_does_not_have(
    tmp_path: Path, text: str, reason: str
) -> None:
    (tmp_path / "map.toml").write_text(text)
    cfg = tmp_path / "bench.toml"
    cfg.write_text('[plc]\ntag_map_file = "map.toml"\n')
    p = subprocess.run(
        [sys.executable, "-m", "bench_server", "check-config", str(cfg)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    line = p.stderr.strip()
    assert line.startswith(f"bench-server: {tmp_path / 'map.toml'}: tags.")
    assert reason in line


def test_the_shipped_map_serves_every_element_pressure() -> None:
    from bench_server.config import load_config
    from bench_server.config.plant import load_bench_params
    from bench_server.config.station import build_image

    cfg = load_config()
    params = load_bench_params(cfg)
    image, _ = build_image(cfg, None, params)
    assert {f"pressure_bar.{e}" for e in params.train.element_names} <= set(image.tags)
