"""The kpki hysteresis (paper Fig. 8): STICK -> SLIP above v0+, SLIP -> STICK below v0-.

Tested on the implementations that run: the linear contact of the friction experiments
(:class:`KpkiFriction`) and the rotational contacts of the server's compiled kernel (and of
the reference engine), where each shift element's slip at the start of a substep decides its
mode for that substep.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench_server.plant.bench import BenchParams, FrictionSolverParams, Matrices
from bench_server.plant.friction import FrictionMode, KpkiFriction
from bench_server.plant.kernel import BatchBench, ReferenceBench
from bench_server.plant.lookup import LookupTable
from bench_server.plant.models.friction_columns import FV_F, FV_FN, FV_MODE, FV_Y, FV_Z
from bench_server.plant.params import FrictionCharacteristic, KpkiParams
from tests.helpers import scopes
from tests.plant.kernel_probe import one_substep_params

STICK, SLIP = 0, 1
K81 = 3  # engaged in 3rd gear
LINEAR = KpkiParams()
ROTATIONAL = FrictionSolverParams()
CHAR = FrictionCharacteristic(0.25, LookupTable.constant(0.2))


def cases(v0p: float, v0m: float) -> list[tuple[int, float, int]]:
    """(mode before, slip speed, mode after): both thresholds strict, either sign."""
    between = (v0p + v0m) / 2.0
    return [
        (STICK, v0p, STICK),
        (STICK, math.nextafter(v0p, math.inf), SLIP),
        (STICK, -math.nextafter(v0p, math.inf), SLIP),
        (STICK, -v0p, STICK),
        (STICK, between, STICK),
        (SLIP, v0m, SLIP),
        (SLIP, math.nextafter(v0m, 0.0), STICK),
        (SLIP, -math.nextafter(v0m, 0.0), STICK),
        (SLIP, -v0m, SLIP),
        (SLIP, between, SLIP),
        (SLIP, 10.0 * v0p, SLIP),
        (STICK, 0.0, STICK),
    ]


@pytest.mark.parametrize(("before", "speed", "after"), cases(LINEAR.v0_plus, LINEAR.v0_minus))
def test_linear_contact_switches_at_v0_plus_and_v0_minus(
    before: int, speed: float, after: int
) -> None:
    kp = KpkiFriction(LINEAR, CHAR)
    kp.mode = (FrictionMode.STICK, FrictionMode.SLIP)[before]
    kp.step(speed, 1.0, 1e-4)
    assert kp.mode is (FrictionMode.STICK, FrictionMode.SLIP)[after]


@pytest.fixture(scope=scopes.module)
def kernel_params(bench_params: BenchParams) -> BenchParams:
    return one_substep_params(bench_params)


class KernelContact:
    """K81 on the kernel, in 3rd gear at rest (its elements in S3 at 10 bar)."""

    engine: type[BatchBench] = BatchBench

    def __init__(self, params: BenchParams) -> None:
        self.b = self.engine(params, 1) if self.engine is BatchBench else self.engine(params)
        self.b.reset("3", 0.0)

    def inject(self, mode: int, slip: float, z: float) -> None:
        fv = self.b.state.friction
        fv[0, K81, FV_Y], fv[0, K81, FV_MODE], fv[0, K81, FV_Z] = slip, mode, z

    def hold_gear3(self) -> None:
        """One substep with the 3rd-gear elements held at 10 bar (identity valve), drives off."""
        b = self.b
        cmd = np.array([[gear3_command(b.params)]])
        off = np.zeros((1, 1), dtype=np.bool_)
        b.run(cmd, ~off, off, np.zeros((1, 1)), np.zeros((1, 1)), record=False)

    def read(self) -> tuple[int, float, float]:
        """(mode, normal force, friction torque) of K81."""
        fv = self.b.state.friction
        return int(fv[0, K81, FV_MODE]), float(fv[0, K81, FV_FN]), float(fv[0, K81, FV_F])

    def integrator(self) -> float:
        return float(self.b.state.friction[0, K81, FV_Z])


class ReferenceContact(KernelContact):
    """The same on the reference engine (the kernel's functions, uncompiled)."""

    engine = ReferenceBench


def gear3_command(params: BenchParams) -> list[float]:
    on = params.train.gears["3"].elements
    return [10.0 if n in on else 0.0 for n in params.train.element_names]


@pytest.fixture(params=["kernel", "reference"])
def contact(request: pytest.FixtureRequest, kernel_params: BenchParams) -> KernelContact:
    """A rotational contact on the kernel the server runs, and on the reference engine."""
    cls = KernelContact if request.param == "kernel" else ReferenceContact
    return cls(kernel_params)


@pytest.mark.parametrize(
    ("before", "speed", "after"),
    cases(ROTATIONAL.v0_plus_rad_s, ROTATIONAL.v0_minus_rad_s),
)
def test_rotational_contact_switches_at_v0_plus_and_v0_minus(
    kernel_params: BenchParams, contact: KernelContact, before: int, speed: float, after: int
) -> None:
    assert kernel_params.friction == ROTATIONAL  # the configured bench uses these thresholds
    contact.inject(before, speed, 0.0)
    contact.hold_gear3()
    assert contact.read()[0] == after


@pytest.mark.parametrize(("mode", "speed"), [(STICK, 1.0), (SLIP, 3.0), (SLIP, -3.0)])
def test_rotational_limit_is_static_when_stuck_and_slip_curve_when_slipping(
    kernel_params: BenchParams, contact: KernelContact, mode: int, speed: float
) -> None:
    """A saturated element transmits ``N (r_i + r_a)/2 mu F_N``, mu by mode (eq. 6)."""
    e = kernel_params.elements[K81]
    z = 1e9 if speed > 0 else -1e9  # drives the loop far beyond the limit
    contact.inject(mode, speed, z)
    contact.hold_gear3()
    f_n = e.f_drag_n + e.piston_area_m2 * (10.0 - e.actuator.p_rs_apply_bar) * 1e5
    mu = e.mu_static if mode == STICK else e.mu_slip(abs(speed))
    got_mode, got_fn, got_f = contact.read()
    assert got_mode == mode
    assert got_fn == pytest.approx(f_n, rel=1e-12)
    assert got_f == pytest.approx(math.copysign(e.geometry_m * mu * f_n, z), rel=1e-12)
    # a saturated element runs the scalar loop with LimPID anti-windup:
    # dz/dt = (K y + (f - u) / Ni) / Ti with u = K y + z
    fr = kernel_params.friction
    k_single = Matrices(kernel_params).k_single[K81]
    u = k_single * speed + z
    want = z + kernel_params.h_s * (k_single * speed + (got_f - u) / fr.ni) / fr.ti_s
    assert contact.integrator() == pytest.approx(want, rel=1e-12)
    assert e.mu_static != e.mu_slip(abs(speed))  # the two levels are told apart
