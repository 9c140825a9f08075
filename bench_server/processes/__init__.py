"""The split mode: the cycle in one process, the endpoints in another.

Composition, like :mod:`bench_server.app`: it joins the runtime (the cycle's side,
:mod:`~bench_server.processes.bridge`) and the endpoints (their process,
:mod:`~bench_server.processes.worker`, against a :mod:`~bench_server.processes.mirror` of
the station).
"""
