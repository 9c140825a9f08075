"""Columns of the effects' parameters ``fx[X_*]`` and state ``env[b, N_*]``.

The non-ideal effects (oil temperature, open-element drag, mesh/spin/pump losses, hydraulic
supply, shaft compliance, temperature-dependent friction) share one parameter vector and one
state row per bench, so that each effect's function takes plain arrays.  An effect whose
flag ``X_ON_*`` is 0 is skipped entirely: its function is not called and the kernel's
arithmetic is the ideal bench's, bit for bit.
"""

# flags, then per effect its parameters (packed by bench_server.plant.effects.pack_effects)
X_ON_OIL, X_ON_DRAG, X_ON_LOSS, X_ON_SUPPLY, X_ON_SHAFT, X_ON_MU = range(6)
# oil: Walther A, B; density at 40 degC and its slope; heat capacity; conditioning set point,
# gain (W/K) and power limits; reference temperature of t_gap and the mu table; fill exponent
X_WA, X_WB, X_RHO40, X_DRHO, X_COIL, X_TSET, X_KCOND, X_PHEAT, X_PCOOL, X_TREF, X_NFILL = range(
    6, 17
)
# drag: aeration onset speed and exponent
X_WCRIT, X_KAER = range(17, 19)
# losses: spin torque at rest, its viscous part per (mm^2/s * rad/s), smoothing speed, pump
# displacement (m^3/rad) over its hydro-mechanical efficiency
X_TSPIN, X_CSPIN, X_WEPS, X_PUMP_D, X_PUMP_ETA = range(19, 24)
# supply: volumetric efficiency, electric pump flow (m^3/s), regulated line pressure and
# relief (bar), leak conductance at the reference viscosity (m^3/s/bar), lube flow (m^3/s),
# line time constant (s), line pressure without the supply effect (bar)
X_ETAV, X_QAUX, X_PREG, X_LEAK, X_QLUBE, X_TLINE, X_PLINE0 = range(24, 31)
# shafts: input and output stiffness (N*m/rad) and damping (N*m*s/rad), dyno inertias
X_KIN, X_CIN, X_KOUT, X_COUT, X_JDIN, X_JDOUT = range(31, 37)
# friction: temperature factor table is Coeffs.mu_t; reference viscosity (mm^2/s, at X_TREF)
X_NUREF = 37
X_COLUMNS = 38

# state per bench: oil temperature (degC), kinematic viscosity (mm^2/s), density (kg/m^3),
# friction factor, fill-speed factor (viscosity), line pressure (bar), fill-speed factor of
# the supply, dyno rotor speeds (rad/s), shaft twists (rad), shaft torques (N*m), the loss
# energy of the present cycle (J) and the powers of the last cycle (W): friction + drag,
# mesh + spin + pump, bench conditioning
N_TOIL, N_NU, N_RHO, N_MUF, N_FILL, N_PLINE, N_SUPF = range(7)
N_WDIN, N_WDOUT, N_PHIIN, N_PHIOUT, N_TSIN, N_TSOUT = range(7, 13)
N_EFRIC, N_EMESH, N_PFRIC, N_PMESH, N_PCOND = range(13, 18)
N_COLUMNS = 18

# columns of the per-element effect coefficients dr[k, D_*]: viscous drag coefficient per
# (rho nu) (m^3 * N*m*s/rad per (kg/m^3 * m^2/s)), fill volume of the stroke (m^3)
D_VISC, D_VFILL = range(2)
D_COLUMNS = 2
