"""Parameter paths into the configuration and the transmission."""

from __future__ import annotations

import pytest

from bench_server.config.loader import load_config, read_toml
from bench_server.config.plant import DEFAULT_TRANSMISSION
from bench_server.config.transmission import TransmissionConfig
from bench_server.core.errors import BenchValueError
from bench_server.fit import paths


def docs() -> tuple[dict, dict]:
    cfg = load_config(None).model_dump()
    tc = TransmissionConfig.model_validate(read_toml(DEFAULT_TRANSMISSION)).model_dump()
    return cfg, tc


def test_get_and_put_a_field_an_entry_and_a_time_constant() -> None:
    cfg, tc = docs()
    p = paths.parse("dynos.input.inertia_kg_m2")
    assert (p.doc, p.keys, p.leaf, p.index) == ("config", ("dynos", "input"), "inertia_kg_m2", None)
    assert paths.get(cfg, p) == 0.15
    paths.put(cfg, p, 0.2)
    assert cfg["dynos"]["input"]["inertia_kg_m2"] == 0.2
    tcp = paths.parse("transmission.actuator.post_gap_pt2.time_constant_s")
    assert tcp.doc == "transmission"
    assert tcp.reciprocal
    assert tcp.leaf == "omega_rad_s"
    assert paths.get(tc, tcp) == 1.0 / 50.0
    paths.put(tc, tcp, 0.025)
    assert tc["actuator"]["post_gap_pt2"]["omega_rad_s"] == 40.0
    mu = paths.parse("friction_characteristic.mu[2]")
    assert paths.get(cfg, mu) == 0.13
    paths.put(cfg, mu, 0.2)
    assert list(cfg["friction_characteristic"]["mu"]) == [0.11, 0.12, 0.2, 0.135]


def test_an_elements_own_characteristic_starts_as_the_shared_one() -> None:
    cfg, _ = docs()
    p = paths.parse("friction_characteristic.elements.K27.mu[1]")
    assert paths.get(cfg, p) == 0.12
    own = cfg["friction_characteristic"]["elements"]["K27"]
    assert own == {
        "mu_static": 0.12,
        "speed_rad_s": [0.0, 20.0, 100.0, 200.0],
        "mu": [0.11, 0.12, 0.13, 0.135],
    }
    paths.put(cfg, p, 0.1)
    assert own["mu"] == [0.11, 0.1, 0.13, 0.135]
    assert list(cfg["friction_characteristic"]["mu"]) == [0.11, 0.12, 0.13, 0.135]


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("dynos.input.inertia", "dynos.input has no field 'inertia'"),
        ("dyno.input.inertia_kg_m2", "the top level has no field 'dyno'"),
        ("friction_characteristic.mu[7]", "mu has 4 entries, no [7]"),
        ("dynos.input.inertia_kg_m2[0]", "inertia_kg_m2 is not a table"),
        ("park_lock.enabled", "True is not a number"),
        ("transmission.actuator.t_gap", "actuator has no field 't_gap'"),
        ("dynos..input", "'' is not a field name"),
        ("friction_characteristic.elements.K27.mu_slip", "K27 has no field 'mu_slip'"),
    ],
)
def test_a_path_that_names_no_number_is_refused_with_the_reason(text: str, reason: str) -> None:
    cfg, tc = docs()

    def value() -> float:
        p = paths.parse(text)
        return paths.get(tc if p.doc == "transmission" else cfg, p)

    with pytest.raises(BenchValueError) as err:
        value()
    assert reason in str(err.value)
