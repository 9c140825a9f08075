"""The TCU's UDS over DoIP (ISO 13400-2) for the automation: doipclient under udsoncan.

``[uds] transport = "doip"`` (or ``--uds-transport doip``) sends the automation's UDS steps
over TCP to the bench's DoIP entity instead of ISO-TP on the CAN bus; the command and status
frames stay on CAN.  The tester connects by IP (no vehicle announcement is awaited, nothing
is broadcast) and activates routing with its source address.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from udsoncan.connections import BaseConnection

    from automation.plan import Uds


def connection(u: Uds) -> BaseConnection:
    """Return a udsoncan connection over a new, routing-activated DoIP socket.

    :raises OSError: the entity cannot be reached or refused the activation.
    :raises ImportError: doipclient is not installed (requirements.lock pins it).
    """
    from doipclient.client import DoIPClient
    from doipclient.connectors import DoIPClientUDSConnector

    client = DoIPClient(  # type: ignore[no-untyped-call]
        u.doip_host, u.doip_address, tcp_port=u.doip_port, client_logical_address=u.tester_address
    )
    conn: BaseConnection = DoIPClientUDSConnector(  # type: ignore[no-untyped-call]
        client, close_connection=True
    )
    return conn
