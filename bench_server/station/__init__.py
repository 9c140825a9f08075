"""The sans-I/O station (:class:`Station`) and its control requests."""

from bench_server.station.station import Station, StationParts

__all__ = ["Station", "StationParts"]
