"""The sans-I/O station (:class:`Station`) and its control requests."""

from bench_server.station.parts import StationParts
from bench_server.station.station import Station

__all__ = ["Station", "StationParts"]
