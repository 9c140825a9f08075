"""Parameter sweeps of test procedures, in process and faster than real time (issue 8)."""
