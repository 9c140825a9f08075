"""The Modbus endpoint on its own event-loop thread, for raw-socket and blocking clients."""

from __future__ import annotations

import asyncio
import socket
import struct
import threading
from typing import TYPE_CHECKING, Any

from bench_server.core.image import ProcessImage
from bench_server.io.modbus_endpoint import ModbusEndpoint

if TYPE_CHECKING:
    from collections.abc import Iterator, Mapping, Sequence

    from bench_server.core.image import Tag


class ModbusThread:
    """A real :class:`ModbusEndpoint` on 127.0.0.1 (a free port), values published first."""

    def __init__(
        self, tags: Sequence[Tag], values: Mapping[str, float] | None = None, unit_id: int = 1
    ) -> None:
        self._tags, self._values, self._unit = tags, dict(values or {}), unit_id
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.ready.wait(10)

    @property
    def port(self) -> int:
        return self.ep.port

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)

        async def boot() -> None:  # pymodbus needs the running loop at construction
            img = ProcessImage(self._tags)
            for name, value in self._values.items():
                img.publish(name, value)
            self.ep = ModbusEndpoint(img, port=0, unit_id=self._unit)
            await self.ep.start()

        self.loop.run_until_complete(boot())
        self.ready.set()
        self.loop.run_forever()

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.ep.close(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


def ask(port: int, frame: bytes) -> bytes:
    """Send one raw Modbus/TCP frame; return the whole answer (its MBAP length ends it)."""
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
        s.sendall(frame)
        data = b""
        while len(data) < 6 or len(data) < 6 + struct.unpack(">H", data[4:6])[0]:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
        return data


def fixtures(tags: Sequence[Tag], values: Mapping[str, float], unit_id: int) -> tuple[Any, Any]:
    """Pytest fixtures ``server`` (one endpoint thread per module) and ``ep`` (its inbox empty).

    In a test module: ``server, ep = fixtures(TAGS, VALUES, UNIT)``.
    """
    import pytest

    @pytest.fixture(scope="module")
    def server() -> Iterator[ModbusThread]:
        srv = ModbusThread(tags, values, unit_id=unit_id)
        yield srv
        srv.stop()

    @pytest.fixture
    def ep(server: ModbusThread) -> ModbusEndpoint:
        server.ep.drain()
        return server.ep

    return server, ep
