"""Core types shared by every layer (standard library only)."""

from bench_server.core.errors import BenchError, ConfigError, PlantDivergedError

__all__ = ["BenchError", "ConfigError", "PlantDivergedError"]
