"""Columns of the friction state ``fv[b, k, FV_*]`` (shared by the shift element and kpki).

Inputs: slip speed ``FV_Y`` and normal force ``FV_FN``.  State: ``FV_MODE`` (STICK 0.0,
SLIP 1.0) and the integrator ``FV_Z``.  Outputs of the last step: torque ``FV_F``, demand
``FV_U`` before the limiter and limit ``FV_LIM``.
"""

FV_MODE, FV_Z, FV_F, FV_U, FV_LIM, FV_Y, FV_FN = range(7)
FV_COLUMNS = 7
