"""Where the station's UDS responses go when more than one channel asks (CAN, DoIP testers).

The TCU has one diagnostic server: one session, one security state, one running routine,
whichever channel a request comes on (an ECU's one diagnostic layer).  A request's immediate
responses go back to whoever asked (the caller of :meth:`UdsRoutes.request`).  What the
server sends later by itself -- ``7F 31 78`` while a routine runs and the routine's final
answer -- goes to the channel whose request started that routine: the CAN channel's into
:attr:`UdsRoutes.out` (the station's ``uds_out``), any other channel's, tagged with the
channel, into :attr:`UdsRoutes.routed` (the station's ``uds_routed``).  So a response never
leaks onto a channel that did not ask for it.  Channels are opaque names chosen by the
endpoints (``"can"``, ``"doip:3"``); the station knows nothing of sockets (sans-I/O).
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench_server.ecu.uds.server import UdsServer
    from bench_server.plant.ports import PlantOutputs

#: the channel of UDS over CAN (ISO-TP), the station's default
CAN = "can"


class UdsRoutes:
    """The UDS server's requests and own responses, each to its channel.

    :param server: the station's UDS server.
    """

    def __init__(self, server: UdsServer) -> None:
        """No routine running yet: its responses would go to CAN."""
        self.server = server
        self.owner = CAN
        self.out: deque[bytes] = deque(maxlen=64)
        self.routed: deque[tuple[str, bytes]] = deque(maxlen=64)

    def request(self, payload: bytes, now_s: float, channel: str = CAN) -> list[bytes]:
        """Answer one request from ``channel``; a routine it starts is that channel's."""
        running = self.server.routine
        out = self.server.request(payload, now_s)
        if self.server.routine is not None and self.server.routine is not running:
            self.owner = channel
        return out

    def poll(self, now_s: float, plant: PlantOutputs | None) -> None:
        """Advance the server's timers; queue what it sends by itself for its channel."""
        due = self.server.poll(now_s, plant)
        if self.owner == CAN:
            self.out.extend(due)
        else:
            self.routed.extend((self.owner, r) for r in due)
