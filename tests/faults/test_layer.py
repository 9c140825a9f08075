"""The fault layer's schedule and models, sans I/O: start, end, triggers, seeds, draws."""

from __future__ import annotations

import numpy as np
import pytest

from bench_server.config.faults import FaultConfig, parse_trigger
from bench_server.core.errors import BenchValueError
from bench_server.faults.layer import FaultLayer
from bench_server.faults.models import Delay, Loss, rng


def spec(**kw: object) -> FaultConfig:
    return FaultConfig.model_validate({"endpoint": "modbus", "kind": "delay", "delay_ms": 1.0,
                                       **kw})  # fmt: skip


def step(layer: FaultLayer, t_s: float, sig: dict[str, object] | None = None) -> list[str]:
    values = {"gear": "3", "plc_mode": "RUNNING", "w_out_rad_s": 100.0, **(sig or {})}
    return [f"{what}:{f.name}" for what, f in layer.update(t_s, values.__getitem__)]


def test_a_fault_starts_at_start_s_and_ends_after_its_duration() -> None:
    layer = FaultLayer([spec(start_s=0.5, duration_s=0.25)])
    assert step(layer, 0.499) == []
    assert layer.active("modbus") == ()
    assert step(layer, 0.5) == ["fault_start:modbus.delay"]
    assert [f.name for f in layer.active("modbus")] == ["modbus.delay"]
    assert layer.active("can") == ()
    assert step(layer, 0.749) == []
    assert step(layer, 0.75) == ["fault_end:modbus.delay"]
    assert layer.active("modbus") == ()
    assert step(layer, 2.0) == []  # a fault does not restart
    assert not layer.pending


def test_a_trigger_starts_it_and_another_ends_it() -> None:
    layer = FaultLayer([spec(when="gear = 4", until="plc_mode = FAULT", start_s=1.0)])
    assert step(layer, 0.5, {"gear": "4"}) == []  # not before start_s
    assert step(layer, 1.0, {"gear": "3"}) == []
    assert step(layer, 1.1, {"gear": "4"}) == ["fault_start:modbus.delay"]
    assert step(layer, 1.2, {"gear": "5"}) == []  # the start trigger need not keep holding
    assert step(layer, 1.3, {"plc_mode": "FAULT"}) == ["fault_end:modbus.delay"]
    f = layer.faults[0]
    assert (f.t_start_s, f.t_end_s) == (1.1, 1.3)


def test_numeric_triggers_compare_numbers() -> None:
    layer = FaultLayer([spec(when="w_out_rad_s >= 150")])
    assert step(layer, 0.0, {"w_out_rad_s": 149.9}) == []
    assert step(layer, 0.1, {"w_out_rad_s": 150.0}) == ["fault_start:modbus.delay"]


def test_live_faults_count_their_times_from_the_injection_and_clear_ends_them() -> None:
    layer = FaultLayer([])
    layer.add(spec(start_s=0.5, stop_s=1.0), t_now_s=10.0)
    assert step(layer, 10.4) == []
    assert step(layer, 10.5) == ["fault_start:modbus.delay"]
    assert step(layer, 11.0) == ["fault_end:modbus.delay"]
    layer.add(spec())
    assert step(layer, 11.1) == ["fault_start:modbus.delay.2"]  # names stay unique
    assert [f.name for f in layer.clear("*")] == ["modbus.delay.2"]
    assert step(layer, 11.2) == ["fault_end:modbus.delay.2"]
    assert layer.clear("*") == []


def test_the_same_seed_draws_the_same_and_another_seed_does_not() -> None:
    def draws(seed: int) -> list[bool]:
        layer = FaultLayer([spec(kind="loss", probability=0.3, delay_ms=0.0)], seed)
        step(layer, 0.0)
        (f,) = layer.active("modbus")
        return [f.hit() for _ in range(200)]

    a, b, c = draws(7), draws(7), draws(8)
    assert a == b
    assert a != c
    assert 30 < sum(a) < 90  # 0.3 of 200 = 60, sigma 6.5: the generator, not a constant


def test_each_fault_has_its_own_generator() -> None:
    """Adding a fault in front does not change the draws of the one after it (own stream)."""

    def draws(faults: list[FaultConfig]) -> list[int]:
        layer = FaultLayer(faults, 3)
        return [layer.faults[-1].g.integers(1 << 30) for _ in range(5)]

    one = draws([spec(name="x"), spec(name="y")])
    assert one == draws([spec(name="x"), spec(name="y")])
    assert one != draws([spec(name="y")])  # the index seeds the stream


def test_uniform_jitter_stays_in_its_band_and_has_its_median() -> None:
    g = rng(1, 0)
    d = Delay(5.0, "uniform", 2.0)
    x = np.array([d.sample_ms(g) for _ in range(4000)])
    assert x.min() >= 3.0
    assert x.max() <= 7.0
    assert abs(float(np.median(x)) - 5.0) < 0.15


def test_a_delay_is_never_negative() -> None:
    g = rng(1, 0)
    d = Delay(1.0, "normal", 5.0)
    x = [d.sample_ns(g) for _ in range(1000)]
    assert min(x) == 0
    assert max(x) > 5_000_000


def test_a_histogram_draws_by_bin_weight() -> None:
    g = rng(2, 0)
    d = Delay(0.0, "histogram", edges_ms=(0.0, 1.0, 10.0), counts=(3.0, 1.0))
    x = np.array([d.sample_ms(g) for _ in range(4000)])
    share = float((x < 1.0).mean())
    assert 0.72 < share < 0.78  # 3/4
    assert d.mean_ms == pytest.approx(0.75 * 0.5 + 0.25 * 5.5)


def test_gilbert_elliott_has_its_rate_and_its_bursts() -> None:
    g = rng(3, 0)
    ge = Loss(burst=(0.02, 0.25, 0.0, 1.0))
    lost = np.array([ge.lost(g) for _ in range(40000)])
    assert ge.rate == pytest.approx(0.02 / 0.27)
    assert abs(float(lost.mean()) - ge.rate) < 0.01
    # bursts: a loss follows a loss far more often than the mean rate
    after_loss = float(lost[1:][lost[:-1]].mean())
    assert after_loss > 0.6  # 1 - p_bg = 0.75


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("gear", "is not 'SIGNAL OP VALUE'"),
        ("speed = 4", "unknown trigger signal 'speed'"),
        ("plc_mode = WALKING", "plc_mode is one of"),
        ("plc_mode > RUNNING", "can only be compared with = or !="),
        ("w_out_rad_s > fast", "is compared with a number"),
    ],
)
def test_bad_triggers_are_refused_with_the_reason(text: str, why: str) -> None:
    with pytest.raises(BenchValueError, match=why):
        parse_trigger(text)
