"""The overlap-shift sweep's parameters, result columns and procedures (no stepping here)."""

from __future__ import annotations

from bench_server.sweep import comm as comm_mod

#: name -> (default, low, high); defaults are the smoke plan's (tested)
PARAMS: dict[str, tuple[float, float, float]] = {
    "tau_ms": (250.0, 0.0, 5000.0),
    "input_torque_nm": (50.0, -400.0, 400.0),
    "output_speed_rad_s": (100.0, 5.0, 600.0),
    "hold_bar": (12.0, 0.0, 16.0),
    "settle_s": (1.0, 0.05, 30.0),
    "duration_s": (3.0, 0.1, 120.0),
    "timeout_s": (10.0, 0.5, 600.0),
    "sync_time_min_ms": (100.0, 0.0, 65535.0),
    "sync_time_max_ms": (700.0, 0.0, 65535.0),
    "max_torque_dip_nm": (250.0, 0.0, 1e5),
    "max_torque_peak_nm": (900.0, 0.0, 1e5),
    "max_tie_up_ms": (8.0, 0.0, 1e5),
    "tie_up_contact_bar": (1.7, 0.01, 16.0),
}
ALIASES = {"tau": "tau_ms", "input_torque": "input_torque_nm", "speed": "output_speed_rad_s"}
#: parameters that must be whole numbers (they travel as integers in the UDS record)
INTEGER = frozenset({"tau_ms"})
#: range of a UUT defect factor parameter ``<kind>.<element>`` (1.0 = the good element)
DEFECT_FACTOR = (0.05, 10.0)


def defect_params(
    kinds: dict[str, float | None], elements: tuple[str, ...]
) -> dict[str, tuple[float, float]]:
    """Return the defect factor parameters ``<kind>.<element>`` -> allowed range.

    Every defect kind with a factor (``bench_server.plant.defects.KINDS``) on every shift
    element: a sweep over ``slow_fill.K27=1:2:0.1`` asks at which severity the procedure
    catches the defect.
    """
    return {f"{k}.{e}": DEFECT_FACTOR for k, f in kinds.items() if f is not None for e in elements}


def defects_of(variant: dict[str, float]) -> dict[str, float]:
    """Return the defect factor parameters of a variant (the names with a dot)."""
    return {k: v for k, v in variant.items() if "." in k}


#: the procedures: the TCU-timed routine 0x0201, or timed by the procedure over CAN
PROCEDURES = ("routine", "timed")

#: CSV columns of a result, in order
COLUMNS = (
    "variant", *PARAMS, "status", "synchronised", "sync_time_ms", "torque_before_nm",
    "torque_dip_nm", "torque_peak_nm", "tie_up_ms", "energy_c1_j", "energy_c2_j", "plc_mode",
    "fault_code",
    "shift_start_s", "simulated_s", "pass_synchronised", "pass_sync_time", "pass_torque_dip",
    "pass_torque_peak", "pass_tie_up", "pass_plc_running", "verdict", "failed", "error",
)  # fmt: skip
#: more columns when the procedure is timed or a communication factor is given (after
#: ``variant``): the procedure, every factor, the realised tau, frames and UDS messages lost
COMM_COLUMNS = (
    "procedure", *comm_mod.FACTORS, "tau_realised_ms", "can_frames_lost", "uds_lost",
)  # fmt: skip


def ns(t_s: float) -> int:
    """Seconds -> whole nanoseconds (the links' times)."""
    return round(t_s * 1e9)


def gear_code(gear: str) -> int:
    """Gear name -> the routine's gear byte (R = 10)."""
    return 10 if gear == "R" else int(gear)
