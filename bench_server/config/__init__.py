"""Configuration: pydantic models of the TOML files, loaded and checked once at start-up.

Only this package imports pydantic; it hands plain frozen dataclasses to the components.
"""

from bench_server.config.loader import load_config
from bench_server.config.schema import BenchConfig

__all__ = ["BenchConfig", "load_config"]
