"""Many benches with parameters of their own, stepped by one compiled kernel call.

:class:`~bench_server.plant.kernel.BatchBench` steps ``n`` benches of one configuration;
:class:`VariantBench` gives each bench its own :class:`~bench_server.plant.bench.BenchParams`
(of the same structure: elements, shafts, table lengths), packed and stacked so that bench
``b`` reads row ``b`` of every coefficient
(:func:`~bench_server.plant.models.bench.run_cycles_each`).  A calibration evaluates a
Jacobian's columns or a population's candidates this way.  :func:`signals` turns the cycle
records into the plant's output signals, named as in telemetry and ``plant.mf4``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchValueError
from bench_server.plant.bench import Matrices
from bench_server.plant.kernel import reset_rows
from bench_server.plant.models.bench import (
    R_LOSS,
    R_PRESSURE,
    R_QDOT_IN,
    R_QDOT_OUT,
    R_T_IN_M,
    R_T_OUT_M,
    R_W_IN,
    R_W_OUT,
    Coeffs,
    Schedule,
    new_state,
    pack,
    record_width,
    run_cycles_each,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from bench_server.plant.bench import BenchParams

F64 = np.float64


def _structure(p: BenchParams) -> tuple[Any, ...]:
    return (p.train.element_names, p.train.dof, p.substeps, p.h_s, p.effects.shafts.enabled)


class VariantBench:
    """``n`` benches, bench ``b`` with ``params[b]``, advanced by one kernel call.

    :raises BenchValueError: if the parameter sets differ in structure (elements, degrees of
        freedom, substeps, a table's length, compliant shafts on or off).
    """

    def __init__(self, params: Sequence[BenchParams]) -> None:
        """Pack every parameter set and stack them; the state is zero (call :meth:`reset`)."""
        if not params:
            raise BenchValueError("need at least one parameter set")
        first = _structure(params[0])
        for i, p in enumerate(params):
            if _structure(p) != first:
                raise BenchValueError(f"parameter set {i} differs in structure from set 0")
        self.params = tuple(params)
        once: dict[int, tuple[Matrices, Coeffs]] = {}  # a set given for several benches
        for p in params:
            if id(p) not in once:
                mx = Matrices(p)
                once[id(p)] = (mx, pack(p, mx))
        self.mx = [once[id(p)][0] for p in params]
        packed = [once[id(p)][1] for p in params]
        stacked = []
        for name in Coeffs._fields:
            arrs = [getattr(c, name) for c in packed]
            if len({a.shape for a in arrs}) != 1:
                raise BenchValueError(f"the parameter sets' {name} tables differ in shape")
            stacked.append(np.ascontiguousarray(np.stack(arrs)))
        self.coeffs = Coeffs(*stacked)
        self.n, self.ne = len(params), len(params[0].elements)
        self.state = new_state(self.n, self.ne, params[0].train.dof)

    def reset(self, b: int, gear: str | None, w_out_rad_s: float, pressure_bar: float) -> None:
        """Put bench ``b`` at rest, or rolling in ``gear`` (as ``BatchBench.reset``)."""
        reset_rows(
            self.params[b],
            self.mx[b].g,
            self.state,
            slice(b, b + 1),
            gear,
            w_out_rad_s,
            pressure_bar,
        )

    def run(self, sched: Schedule) -> NDArray[F64]:
        """Advance every bench through ``sched`` (``(n, cycles, ...)``); return the records."""
        nc = sched.cmd.shape[1]
        if sched.cmd.shape != (self.n, nc, self.ne):
            raise BenchValueError(
                f"cmd must have shape ({self.n}, cycles, {self.ne}), got {sched.cmd.shape}"
            )
        rec = np.zeros((self.n, nc, record_width(self.ne)))
        p = self.params[0]
        run_cycles_each(self.coeffs, self.state, sched, p.substeps, p.h_s, rec)
        return rec


def signal_names(elements: Sequence[str]) -> tuple[str, ...]:
    """Return the signals :func:`signals` gives, by their telemetry and MF4 names."""
    per = ("pressures_bar", "slip_rad_s", "element_torque_nm")
    return (
        "w_in_rad_s",
        "w_out_rad_s",
        "t_in_nm",
        "t_out_nm",
        "loss_power_w",
        *(f"{s}.{e}" for s in per for e in elements),
        "oil_temperature_c",
        "line_pressure_bar",
    )


def signals(rec: NDArray[F64], p: BenchParams, names: Sequence[str]) -> NDArray[F64]:
    """Return the signals ``names`` of one bench's records ``rec`` ``(cycles, width)``.

    The torques are the torque flanges' (as ``PlantOutputs.t_in_nm``/``t_out_nm``): the
    shafts' with compliant shafts, the machine torque less its rotor's inertia torque
    otherwise.
    """
    ne = len(p.elements)
    els = p.train.element_names
    x = R_PRESSURE + 3 * ne
    out = np.empty((len(names), rec.shape[0]))
    for i, name in enumerate(names):
        if name == "w_in_rad_s":
            v = rec[:, R_W_IN]
        elif name == "w_out_rad_s":
            v = rec[:, R_W_OUT]
        elif name == "t_in_nm":
            if p.effects.shafts.enabled:
                v = rec[:, x + 2]
            else:
                v = rec[:, R_T_IN_M] - p.input_dyno.inertia_kg_m2 * rec[:, R_QDOT_IN]
        elif name == "t_out_nm":
            if p.effects.shafts.enabled:
                v = -rec[:, x + 3]
            else:
                v = -(rec[:, R_T_OUT_M] - p.output_dyno.inertia_kg_m2 * rec[:, R_QDOT_OUT])
        elif name == "loss_power_w":
            v = rec[:, R_LOSS]
        elif name == "oil_temperature_c":
            v = rec[:, x]
        elif name == "line_pressure_bar":
            v = rec[:, x + 1]
        else:
            sig, _, el = name.partition(".")
            base = {"pressures_bar": 0, "slip_rad_s": 1, "element_torque_nm": 2}.get(sig)
            if base is None or el not in els:
                raise BenchValueError(f"{name!r} is not a plant signal a record holds")
            v = rec[:, R_PRESSURE + base * ne + els.index(el)]
        out[i] = v
    return out
