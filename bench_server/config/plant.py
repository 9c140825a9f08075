"""Load the transmission description and build the bench plant's parameters.

``load_bench_params(cfg, config_path)`` resolves ``plant.transmission_file`` (relative to
the main configuration file; the built-in 9G-TRONIC file when unset), validates it, builds
the gear train (refusing ill-posed gears with the gear and its elements named) and returns
:class:`~bench_server.plant.bench.BenchParams`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from bench_server.config.checks import actuator_problems
from bench_server.config.convert import actuator_params
from bench_server.config.effects import effects_params, shaft_problems
from bench_server.config.loader import read_toml, validation_error
from bench_server.config.transmission import TransmissionConfig
from bench_server.core.errors import ConfigError
from bench_server.plant.bench import BenchParams, FrictionSolverParams
from bench_server.plant.dyno import InputDynoParams, OutputDynoParams
from bench_server.plant.gains import mode_poles
from bench_server.plant.gearset import (
    ElementSpec,
    GearTrain,
    GearTrainError,
    GearTrainSpec,
    PlanetarySet,
)
from bench_server.plant.lookup import LookupTable
from bench_server.plant.park_lock import ParkLockParams
from bench_server.plant.poles import euler_check
from bench_server.plant.shift_element import ShiftElementParams

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig

#: the built-in transmission (a copy of configs/at_9speed.toml, kept equal by a test)
DEFAULT_TRANSMISSION = Path(__file__).with_name("data") / "at_9speed.toml"


def transmission_path(cfg: BenchConfig, config_path: str | Path | None) -> Path:
    """Return the transmission file a bench configuration refers to."""
    name = cfg.plant.transmission_file
    if name is None:
        return DEFAULT_TRANSMISSION
    base = Path(config_path).parent if config_path is not None else Path.cwd()
    return base / name


def _train_spec(tc: TransmissionConfig) -> GearTrainSpec:
    gs = tc.gearset
    return GearTrainSpec(
        sets=tuple(PlanetarySet(s.name, s.z_sun, s.z_ring) for s in gs.sets),
        shafts=tuple((name, sh.members) for name, sh in gs.shafts.items()),
        inertia_kg_m2=tuple(sh.inertia_kg_m2 for sh in gs.shafts.values()),
        elements=tuple(ElementSpec(n, e.kind, e.shafts) for n, e in gs.elements.items()),
        input_shaft=gs.input_shaft,
        output_shaft=gs.output_shaft,
        gears=tuple(gs.gears.items()),
    )


@functools.lru_cache(maxsize=16)
def _gear_train(spec: GearTrainSpec) -> GearTrain:
    """Build the gear train of ``spec`` once (its exact kinematics take ~0.1 s)."""
    return GearTrain(spec)


def load_transmission(
    path: str | Path, h_s: float, data: dict[str, Any] | None = None
) -> tuple[TransmissionConfig, GearTrain]:
    """Read and check a transmission file (or its ``data``, already read); build its gear train.

    :raises ConfigError: naming the file, field and reason.
    """
    source = str(path)
    try:
        tc = TransmissionConfig.model_validate(read_toml(Path(path)) if data is None else data)
    except ValidationError as err:
        field, reason = validation_error(err)
        raise ConfigError(source, field, reason) from err
    problems = [(f"actuator.{f}", r) for f, r in actuator_problems(tc.actuator, h_s)]
    names = set(tc.gearset.elements)
    for missing in sorted(names - set(tc.shift_elements)):
        problems.append((f"shift_elements.{missing}", "missing: every element needs its physics"))
    for extra in sorted(set(tc.shift_elements) - names):
        problems.append((f"shift_elements.{extra}", "not an element of the gear set"))
    fr = tc.friction
    if fr.v0_minus_rad_s >= fr.v0_plus_rad_s:
        problems.append(
            ("friction.v0_minus_rad_s", f"{fr.v0_minus_rad_s} must be below v0_plus_rad_s")
        )
    ti_min = 4.0 * h_s / fr.kappa
    if fr.ti_s < ti_min:
        problems.append(
            (
                "friction.ti_s",
                f"{fr.ti_s:g} s lets the slip modes oscillate: real poles need "
                f"Ti >= 4 h / kappa = {ti_min:g} s",
            )
        )
    elif not euler_check(mode_poles(fr.kappa, h_s, fr.ti_s), h_s).no_sign_flip:
        problems.append(("friction.kappa", f"{fr.kappa} flips sign with explicit Euler"))
    if problems:
        raise ConfigError(source, *problems[0])
    try:
        train = _gear_train(_train_spec(tc))
    except GearTrainError as err:
        raise ConfigError(source, err.field, str(err)) from err
    return tc, train


def _element(cfg: BenchConfig, tc: TransmissionConfig, name: str) -> ShiftElementParams:
    e = tc.shift_elements[name]
    fc = cfg.friction_characteristic
    if fc.enabled:  # the configured characteristic replaces the transmission file's
        own = fc.elements.get(name, fc)
        mu_static, mu_slip = own.mu_static, LookupTable(own.speed_rad_s, own.mu)
    else:
        mu_static, mu_slip = (
            e.mu_static,
            LookupTable(tuple(e.mu_slip.speed_rad_s), tuple(e.mu_slip.mu)),
        )
    return ShiftElementParams(
        name=name,
        actuator=actuator_params(tc.actuator),
        piston_area_m2=e.piston_area_m2,
        n_surfaces=e.n_surfaces,
        r_inner_m=e.r_inner_m,
        r_outer_m=e.r_outer_m,
        mu_static=mu_static,
        mu_slip=mu_slip,
        drag_torque_nm=e.drag_torque_nm,
    )


def load_bench_params(
    cfg: BenchConfig,
    config_path: str | Path | None = None,
    transmission: dict[str, Any] | None = None,
) -> BenchParams:
    """Build the bench plant's parameters from a validated bench configuration.

    :param transmission: the transmission file's data, when already read (and changed: a
        calibration's candidate); its file's name still names it in errors.
    :raises ConfigError: for a bad transmission file or an ill-posed gear.
    """
    h = cfg.solver.step_s
    path = transmission_path(cfg, config_path)
    tc, train = load_transmission(path, h, transmission)
    n = cfg.plant.cycle_s / h
    if abs(n - round(n)) > 1e-9:
        raise ConfigError(
            str(config_path or "<built-in defaults>"),
            "plant.cycle_s",
            f"{cfg.plant.cycle_s:g} s is not a whole number of solver steps of {h:g} s",
        )
    di, do = cfg.dynos.input, cfg.dynos.output
    for name in cfg.friction_characteristic.elements:
        if name not in train.element_names:
            raise ConfigError(
                str(config_path or "<built-in defaults>"),
                f"friction_characteristic.elements.{name}",
                f"not an element of the transmission ({', '.join(train.element_names)})",
            )
    if cfg.shafts.enabled:
        for field, reason in shaft_problems(
            cfg.shafts, train.reduced_inertia(), di.inertia_kg_m2, do.inertia_kg_m2, h
        ):
            raise ConfigError(str(config_path or "<built-in defaults>"), field, reason)
    fr = tc.friction
    return BenchParams(
        train=train,
        elements=tuple(_element(cfg, tc, name) for name in train.element_names),
        input_dyno=InputDynoParams(
            di.inertia_kg_m2,
            di.torque_max_nm,
            di.speed_max_rad_s,
            di.speed_limiter_nm_s_rad,
            di.torque_time_constant_s,
        ),
        output_dyno=OutputDynoParams(
            do.inertia_kg_m2, do.torque_max_nm, do.kp_nm_s_rad, do.ti_s, do.torque_time_constant_s
        ),
        friction=FrictionSolverParams(
            fr.kappa, fr.ti_s, fr.ni, fr.v0_plus_rad_s, fr.v0_minus_rad_s
        ),
        h_s=h,
        cycle_s=cfg.plant.cycle_s,
        park=ParkLockParams(**cfg.park_lock.model_dump()),
        effects=effects_params(cfg),
    )
