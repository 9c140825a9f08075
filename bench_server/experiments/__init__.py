"""Experiments that reproduce the paper's component results (friction, actuator).

Each experiment is a pure function of a validated configuration returning a JSON-able dict
and the traces needed for its figures; :mod:`bench_server.experiments.figures` draws them.
"""
