"""bench-server: a software-in-the-loop emulation of an automatic-transmission EOL test bench.

Only the version is exported here; nothing heavy is imported on ``import bench_server``.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
