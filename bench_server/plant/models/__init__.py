"""The plant's equations, one compiled function per model (numba ``@njit``).

Every function here is plain Python on floats and NumPy arrays; numba compiles it for the
bench kernel (:mod:`bench_server.plant.kernel`), and the same source run uncompiled
(:func:`bench_server.plant.models.pure.uncompiled`) is the readable reference.  State and
parameters travel in a few named containers (``NamedTuple`` of arrays); the column constants
of a 2-D parameter array live next to the container that holds it.

* :mod:`.lookup` -- table interpolation with end-value hold;
* :mod:`.actuator` -- Moore machine S1..S4, gap variable, blended PT2 pair (paper 2.1);
* :mod:`.shift_element` -- normal force on the disc pack and capacity (paper eq. 6);
* :mod:`.friction` -- the coupled kpki friction loop (paper 2.2);
* :mod:`.dyno` -- input machine in torque control, output machine in speed control;
* :mod:`.gear_train` -- the reduced dynamics ``M dq/dt = ...`` and the slips ``y = g q``.
"""
