"""Park lock: park gear on the output shaft, pawl, ratchet, backlash contact, release.

Per substep ``h``, from the output shaft speed ``w`` at the step's start (symplectic Euler:
the angle moves with the speed the last step produced)::

    phi += h w
    gap  = mod(phi - phi0, 2 pi / z) < theta_gap          # pawl above a usable gap
    P    = P commanded  or  not pump                       # emergency P: oil lost, spring wins

Pawl states ``PARK_OUT`` (lifted), ``PARK_TIP`` (on a tooth tip, spring loaded),
``PARK_DROP`` (falling into the gap under it) and ``PARK_ENGAGED``:

* P and not engaged: on a gap the pawl drops, ``pos += h / t_drop``; at ``pos = 1`` it is
  seated and the lock angle is the gap centre (moved into the backlash if the pawl entered off
  centre: the taper centres it, contact starts without penetration).  Leaving the gap before
  that, the flank throws it out: a ratchet, counted, with one impact impulse ``J_r`` against
  the motion (a torque ``-sign(w) J_r / h`` for one substep); it is back on the tip.  So it
  seats only below ``w_max = theta_gap / t_drop``, and ratchets once per pitch above it.
* engaged, a stiff backlash contact, unilateral (it pushes, never pulls)::

      T = -(k dz(phi - phi_lock, beta / 2) + c w)   while in contact, 0 in the backlash

  ``dz`` is the dead zone of half width ``beta / 2``.
* not P while engaged: the pawl comes out only if ``F_act > F_spring + mu_p |T| / r_park``
  (the flank friction of the held torque); otherwise it stays in (release blocked, flagged)
  until the load falls.  Not P and not engaged: the pawl is lifted.

Returns the park torque on the output shaft for this step; ``pv[PV_TORQUE]`` keeps it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.plant.park_lock import ParkLockParams

F64 = np.float64

# entries of the park coefficient array
(PK_ON, PK_PITCH, PK_GAP, PK_OFFSET, PK_HALF_BETA, PK_TDROP, PK_K, PK_C, PK_IMPULSE,
 PK_F_SPRING, PK_MU, PK_R, PK_F_ACT) = range(13)  # fmt: skip
PARK_COEFFS = 13
# columns of the park state pv[b]: pawl state, drop position 0..1, output shaft angle (rad),
# lock angle (rad), index of the gap being dropped into, ratchet count, park torque of the
# last step (N*m), release blocked in the last step (1/0)
PV_STATE, PV_POS, PV_PHI, PV_LOCK, PV_GAP, PV_RATCHETS, PV_TORQUE, PV_BLOCKED = range(8)
PARK_STATES = 8
# pawl states (PV_STATE)
PARK_OUT, PARK_TIP, PARK_DROP, PARK_ENGAGED = 0.0, 1.0, 2.0, 3.0


def park_coeffs(p: ParkLockParams) -> NDArray[F64]:
    """Pack the park lock's parameters into one array indexed by ``PK_*``."""
    return np.array(
        [
            1.0 if p.enabled else 0.0,
            2.0 * math.pi / p.teeth,
            p.gap_angle_rad,
            p.gap_offset_rad,
            0.5 * p.backlash_rad,
            p.drop_time_s,
            p.stiffness_nm_rad,
            p.damping_nm_s_rad,
            p.ratchet_impulse_nm_s,
            p.spring_force_n,
            p.flank_friction,
            p.pitch_radius_m,
            p.release_force_n,
        ]
    )


@njit(cache=True, inline="always")
def park_lock(
    pc: NDArray[F64], pv: NDArray[F64], w: float, p_cmd: bool, pump: bool, h: float
) -> float:
    """One step ``h`` of one bench's park lock at output speed ``w``; return its torque."""
    phi = pv[PV_PHI] + h * w
    pv[PV_PHI] = phi
    pitch = pc[PK_PITCH]
    rel = phi - pc[PK_OFFSET]
    gap_i = math.floor(rel / pitch)
    in_gap = rel - gap_i * pitch < pc[PK_GAP]
    want_p = p_cmd or not pump
    st = pv[PV_STATE]
    t = 0.0
    pv[PV_BLOCKED] = 0.0
    if st == PARK_ENGAGED:
        x = phi - pv[PV_LOCK]
        hb = pc[PK_HALF_BETA]
        if x > hb:
            t = -(pc[PK_K] * (x - hb) + pc[PK_C] * w)
            t = t if t < 0.0 else 0.0
        elif x < -hb:
            t = -(pc[PK_K] * (x + hb) + pc[PK_C] * w)
            t = t if t > 0.0 else 0.0
        if not want_p:
            need = pc[PK_F_SPRING] + pc[PK_MU] * abs(t) / pc[PK_R]
            if pc[PK_F_ACT] > need:
                pv[PV_STATE] = PARK_OUT
                pv[PV_POS] = 0.0
                t = 0.0
            else:
                pv[PV_BLOCKED] = 1.0
    elif want_p:
        if st == PARK_DROP:
            if in_gap and gap_i == pv[PV_GAP]:
                pos = pv[PV_POS] + h / pc[PK_TDROP]
                if pos >= 1.0 - 1e-9:
                    pos = 1.0
                    pv[PV_STATE] = PARK_ENGAGED
                    off = gap_i * pitch + 0.5 * pc[PK_GAP] - rel
                    hb = pc[PK_HALF_BETA]
                    off = hb if off > hb else (-hb if off < -hb else off)
                    pv[PV_LOCK] = phi + off
                pv[PV_POS] = pos
            else:
                pv[PV_RATCHETS] += 1.0
                pv[PV_STATE] = PARK_TIP
                pv[PV_POS] = 0.0
                j = pc[PK_IMPULSE] / h
                t = -j if w > 0.0 else (j if w < 0.0 else 0.0)
        elif in_gap:
            pv[PV_STATE] = PARK_DROP
            pv[PV_GAP] = gap_i
            pv[PV_POS] = 0.0
        else:
            pv[PV_STATE] = PARK_TIP
    else:
        pv[PV_STATE] = PARK_OUT
        pv[PV_POS] = 0.0
    pv[PV_TORQUE] = t
    return t
