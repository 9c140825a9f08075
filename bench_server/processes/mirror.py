"""The station as the endpoint process sees it: the cycle's outputs, its in-ports as queues.

In the split mode (``runtime.processes = "split"``) the station runs in the cycle process;
the endpoints run unchanged against a :class:`StationMirror`.  Its out-ports are what the
cycle published (the plant's outputs, the audit entries, the UDS responses, a few signals of
the PLC and the TCU, the process image in shared memory); its in-ports (:meth:`write`,
:meth:`receive`, :meth:`uds_request`) append commands to :attr:`commands`, which the
endpoint process sends to the cycle in one batch per drain.  A UDS request is answered by
the cycle that takes it; its responses come back in :attr:`uds_out`, which the CAN endpoint
sends as it sends the station's own, or, for a request from another channel (a DoIP tester),
tagged with that channel in :attr:`uds_routed` (:mod:`bench_server.station.uds_routes`).
"""

from __future__ import annotations

from collections import deque
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from bench_server.plant.ports import PlantInputs, PlantOutputs
from bench_server.plc.program import Fault, Mode
from bench_server.station.uds_routes import CAN

if TYPE_CHECKING:
    from bench_server.core.image import ProcessImage
    from bench_server.io.can_matrix import CanMatrix
    from bench_server.plant.bench import BenchParams
    from bench_server.runtime.seqlock import Seqlock

#: the PLC and TCU values the cycle sends with each cycle (fault triggers read them)
SIGNALS = ("gear", "plc_mode", "plc_fault", "uds_session", "oil_c", "tcu_timed_out")


def signals_of(station: Any) -> tuple[Any, ...]:
    """Return the values of :data:`SIGNALS` of a real station (cycle side)."""
    return (
        station.tcu.gear, station.plc.mode, station.plc.fault, int(station.uds.session),
        station.plc.oil_c, station.tcu.timed_out,
    )  # fmt: skip


class StationMirror:
    """What the endpoints read and write of a station that runs in another process.

    :param params: the bench's parameters (the same configuration as the cycle's).
    :param image: the process image the fieldbus endpoints serve (None: none), bound to
        ``values`` (the shared-memory snapshot) here.
    :param matrix: the CAN matrix (static facts: ids, protection), not stepped here.
    :param values: the shared-memory seqlock of the image's values.
    :param names: the image's names in the order the cycle writes them.
    """

    def __init__(
        self,
        params: BenchParams,
        image: ProcessImage | None,
        matrix: CanMatrix | None,
        values: Seqlock | None,
        names: list[str],
    ) -> None:
        """Nothing has arrived yet: the station's start state as far as it is known."""
        self.params = params
        self.image = image
        self.matrix = matrix
        self.last: PlantOutputs | None = None
        self.inputs: PlantInputs | None = None  # those that produced last
        self.t_s = 0.0
        self.k = -1
        self.paused = False
        self.audit: deque[tuple[float, str, dict[str, Any]]] = deque(maxlen=200_000)
        self.uds_out: deque[bytes] = deque(maxlen=64)
        self.uds_routed: deque[tuple[str, bytes]] = deque()  # sent on arrival: unbounded
        self.unknown_frames = 0
        self.timing: Any = None
        self.commands: list[tuple[Any, ...]] = []
        self.tcu = SimpleNamespace(gear=None, timed_out=False)
        self.plc = SimpleNamespace(mode=Mode.OFF, fault=Fault.NONE, oil_c=0.0)
        self.uds = SimpleNamespace(session=1)
        self._values = values
        self.torn_retries = 0
        if image is not None and values is not None:
            image.bind(names, self._image_values)

    def _image_values(self) -> list[float]:
        assert self._values is not None
        _, v = self._values.read()
        self.torn_retries = self._values.retries
        out: list[float] = v.tolist()
        return out

    # -- what the cycle sent ---------------------------------------------------------------
    def update(self, msg: tuple[Any, ...]) -> None:
        """Take one cycle's ``out`` message (see :mod:`bench_server.processes.bridge`)."""
        _, k, t_s, paused, last, audit, uds, sig, timing, unknown = msg[:10]
        self.k, self.t_s, self.paused, self.timing = k, t_s, paused, timing
        if last is not None:
            self.last = PlantOutputs(*last)
        self.audit.extend(audit)
        self.uds_out.extend(uds)
        if len(msg) > 11:
            self.uds_routed.extend(msg[11])
        if len(msg) > 12:
            self.inputs = PlantInputs(*msg[12])
        self.unknown_frames = unknown
        gear, mode, fault, session, oil, timed_out = sig
        self.tcu.gear, self.tcu.timed_out = gear, timed_out
        self.plc.mode, self.plc.fault, self.plc.oil_c = mode, fault, oil
        self.uds.session = session
        if self.image is not None:
            self.image.invalidate()

    # -- in-ports: queued for the cycle -----------------------------------------------------
    def write(self, name: str, value: float, source: str = "control") -> None:
        """Queue one PLC command (checked against its tag by the endpoint)."""
        self.commands.append(("w", name, value, source))

    def receive(self, can_id: int, data: bytes, extended: bool = False) -> None:
        """Queue one CAN frame that is not ISO-TP."""
        self.commands.append(("rx", can_id, data, extended))

    def uds_request(self, payload: bytes, channel: str = CAN) -> list[bytes]:
        """Queue one UDS request; its responses arrive in :attr:`uds_out` (or uds_routed)."""
        self.commands.append(("uds", payload) if channel == CAN else ("uds", payload, channel))
        return []

    def tx_due(self) -> list[tuple[int, bytes]]:
        """Return nothing: the cycle sends its due frames the moment it has encoded them."""
        return []

    def take_commands(self) -> list[tuple[Any, ...]]:
        """Return the queued commands and start a new batch."""
        out, self.commands = self.commands, []
        return out
