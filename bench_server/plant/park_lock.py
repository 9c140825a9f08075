"""Parameters of the park lock: park gear on the transmission output shaft and its pawl.

The equations are :func:`bench_server.plant.models.park_lock.park_lock`.  In words: a gear
of ``teeth`` teeth sits on the output shaft; between two teeth a usable gap of
``gap_angle_rad`` lets the pawl in.  Commanded to P, the spring pushes the pawl onto the
tooth tips; when a gap comes under it, it drops for ``drop_time_s``.  It seats only if the
gap is still under it when the drop is done, so above ``w_max = gap_angle / drop_time`` the
next flank throws it out (it ratchets).  Seated, the gear can turn by the backlash
``backlash_rad`` and then meets a stiff, damped contact.  Release needs the actuator to beat
the spring and the flank friction of the held torque.

The defaults are estimates for a 9-tooth park gear of a passenger-car automatic (see
docs/models.md, "Park lock").
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ParkLockParams:
    """Park gear and pawl; ``enabled`` false leaves the plant exactly as without a park lock."""

    enabled: bool = False
    teeth: int = 9
    gap_angle_rad: float = 0.2
    gap_offset_rad: float = 0.0
    backlash_rad: float = 0.1
    drop_time_s: float = 0.02
    stiffness_nm_rad: float = 1.0e5
    damping_nm_s_rad: float = 200.0
    ratchet_impulse_nm_s: float = 0.02
    spring_force_n: float = 50.0
    flank_friction: float = 0.15
    pitch_radius_m: float = 0.05
    release_force_n: float = 3000.0

    @property
    def ratchet_speed_rad_s(self) -> float:
        """``w_max = gap_angle / drop_time``: the fastest output speed the pawl can seat at."""
        return self.gap_angle_rad / self.drop_time_s

    @property
    def release_limit_nm(self) -> float:
        """Largest held torque the actuator can still pull the pawl out against."""
        f = self.release_force_n - self.spring_force_n
        return max(0.0, f) * self.pitch_radius_m / self.flank_friction
