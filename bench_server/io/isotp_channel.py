"""ISO-TP on fixed ids, driven by the cycle.

:class:`IsoTpChannel` wraps can-isotp's sans-I/O ``TransportLayerLogic``: the cycle feeds it
the frames of its receive id and calls :meth:`IsoTpChannel.process`; what it sends goes out
through the CAN endpoint (and so through the fault layer's ``can`` faults).
"""

from __future__ import annotations

import collections
from typing import TYPE_CHECKING, Any

import isotp

if TYPE_CHECKING:
    import can

    from bench_server.io.can_endpoint import CanEndpoint


class IsoTpChannel:
    """ISO-TP on fixed ids, driven by the cycle.

    :param endpoint: the CAN endpoint frames are sent on.
    :param rxid: id of the tester's requests (e.g. 0x7E1).
    :param txid: id of our responses (e.g. 0x7E9).
    :param params: can-isotp parameters (``stmin``, ``blocksize``, ``tx_padding``, ...).
    """

    def __init__(
        self, endpoint: CanEndpoint, rxid: int, txid: int, params: dict[str, Any] | None = None
    ) -> None:
        """Build the transport logic."""
        self.endpoint = endpoint
        self.rxid = rxid
        self._inbox: collections.deque[isotp.CanMessage] = collections.deque(maxlen=256)
        self.errors = 0
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rxid, txid=txid)
        self.layer = isotp.TransportLayerLogic(
            rxfn=self._rx,
            txfn=self._tx,
            address=address,
            error_handler=self._error,
            params={"blocking_send": False, "tx_padding": 0x00, **(params or {})},
        )

    def _rx(self, timeout: float) -> isotp.CanMessage | None:
        return self._inbox.popleft() if self._inbox else None

    def _tx(self, msg: isotp.CanMessage) -> None:
        self.endpoint.send(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)

    def _error(self, exc: Exception) -> None:
        self.errors += 1

    def feed(self, msg: can.Message) -> None:
        """Hand over one received frame of our receive id."""
        self._inbox.append(
            isotp.CanMessage(
                arbitration_id=msg.arbitration_id,
                data=bytes(msg.data),
                dlc=msg.dlc,
                extended_id=msg.is_extended_id,
            )
        )

    def process(self) -> list[bytes]:
        """Run the ISO-TP state machines; return the complete payloads received."""
        while True:
            self.layer.process()
            if not self._inbox:
                break
        out = []
        while self.layer.available():
            payload = self.layer.recv()
            if payload is not None:
                out.append(bytes(payload))
        return out

    def send(self, payload: bytes) -> None:
        """Queue one payload (sent over the next ``process`` calls)."""
        self.layer.send(payload)
        self.layer.process(do_rx=False)
