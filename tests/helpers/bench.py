"""A station with endpoint kinds stepped by hand: no timer, no sockets opened.

The endpoints are the real kinds of ``bench_server.io`` (their ``drain``/``emit``/``status``),
attached to a bus or publisher the test made, or never opened at all (the control kind queues
requests without its socket).  The cycle and the ``status`` reply are the runtime's own
(:class:`bench_server.app.Run`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from bench_server.app import Run
from bench_server.config.station import station_parts
from bench_server.io.can_endpoint import CanKind
from bench_server.io.control import ControlKind
from bench_server.io.endpoint import EndpointContext
from bench_server.io.supervisor import Supervisor
from bench_server.io.telemetry import TelemetryKind
from bench_server.station import Station

if TYPE_CHECKING:
    from bench_server.config.schema import BenchConfig
    from bench_server.io.can_endpoint import CanEndpoint
    from bench_server.io.can_matrix import CanMatrix
    from bench_server.plant.bench import BenchParams


class HandBench(Run):
    """A station, its control queue and optionally CAN and telemetry, stepped by hand."""

    def __init__(
        self,
        cfg: BenchConfig,
        params: BenchParams,
        plant: Any,
        can: CanEndpoint | None = None,
        matrix: CanMatrix | None = None,
        publisher: Any = None,
        image: bool = False,
    ) -> None:
        station = Station(station_parts(cfg, params, plant, None, matrix, image))
        super().__init__(station, Supervisor())
        self.stopped = False
        ctx = EndpointContext(cfg, station, None, self._stopped, self.status, self.timing)
        self.can: CanKind | None = None
        if can is not None:
            self.can = CanKind(ctx)
            self.can.attach(can)
            self.sup.endpoints.append(self.can)
        self.control = ControlKind(ctx)
        self.sup.endpoints.append(self.control)
        if publisher is not None:
            tele = TelemetryKind(ctx)
            tele.publisher = publisher
            self.sup.endpoints.append(tele)

    def _stopped(self) -> None:
        self.stopped = True
