"""Recording of a run: plant signals to MF4 (asammdf), CAN traffic to BLF and ASC (python-can).

The cycle only copies values into preallocated buffers (:meth:`Recorder.sample`,
:meth:`Recorder.frame`); a writer thread appends full buffers to the MDF and feeds python-can's
writers, so file I/O and compression never run in the cycle.  :meth:`Recorder.close` (on
SIGTERM, ``stop``, ``--duration`` or a failure) drains what is left and writes complete files:
``plant.mf4``, ``can.blf``, ``can.asc``.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from asammdf import MDF, Signal

from bench_server.core.errors import ConfigError
from bench_server.core.signals import unit_of
from bench_server.io.endpoint import Endpoint

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from bench_server.io.endpoint import EndpointContext
    from bench_server.station import Station

CHUNK = 1000


class Recorder:
    """Writes one run's recording into ``out_dir``.

    :param out_dir: created if missing.
    :param channels: ``(name, unit)`` of each recorded plant value, in :meth:`sample` order.
    :param can_log: also write the CAN traffic (BLF and ASC).
    """

    def __init__(
        self, out_dir: str | Path, channels: Sequence[tuple[str, str]], can_log: bool = True
    ) -> None:
        """Open the files; start the writer thread."""
        logging.getLogger("asammdf").setLevel(logging.ERROR)
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.channels = list(channels)
        self._t = np.empty(CHUNK)
        self._v = np.empty((CHUNK, len(self.channels)))
        self._n = 0
        self.samples = 0
        self.frames = 0
        self.error: str | None = None
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._mdf = MDF(version="4.10")
        self._group: int | None = None
        self._writers: list[can.Listener] = []
        if can_log:
            self._writers = [
                can.BLFWriter(self.dir / "can.blf"),
                can.ASCWriter(self.dir / "can.asc"),
            ]
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # -- cycle side --------------------------------------------------------------------
    def sample(self, t_s: float, values: Sequence[float]) -> None:
        """Record one row of plant values at simulated time ``t_s``."""
        i = self._n
        self._t[i] = t_s
        self._v[i] = values
        self._n = i + 1
        if self._n == CHUNK:
            self._q.put((self._t, self._v))
            self._t, self._v = np.empty(CHUNK), np.empty((CHUNK, len(self.channels)))
            self._n = 0

    def frame(self, msg: can.Message) -> None:
        """Record one CAN frame (received or sent; its timestamp is kept)."""
        self.frames += 1
        self._q.put(msg)

    # -- writer thread ------------------------------------------------------------------
    def _append(self, t: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        if t.size == 0:
            return
        if self._group is None:
            sigs = [
                Signal(v[:, k].copy(), t.copy(), name=name, unit=unit)
                for k, (name, unit) in enumerate(self.channels)
            ]
            self._mdf.append(sigs, comment="bench-server plant signals", common_timebase=True)
            self._group = len(self._mdf.groups) - 1
        else:
            self._mdf.extend(
                self._group,
                [(t.copy(), None)] + [(v[:, k].copy(), None) for k in range(v.shape[1])],
            )
        self.samples += t.size

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                if isinstance(item, can.Message):
                    for w in self._writers:
                        w.on_message_received(item)
                else:
                    self._append(*item)
            except Exception as err:
                self.error = self.error or f"{type(err).__name__}: {err}"

    def close(self) -> None:
        """Drain, write and close every file (idempotent)."""
        if not self._thread.is_alive():
            return
        self._q.put((self._t[: self._n].copy(), self._v[: self._n].copy()))
        self._n = 0
        self._q.put(None)
        self._thread.join()
        for w in self._writers:
            w.stop()
        try:
            if self._group is None:  # nothing sampled: an empty but valid file
                self._mdf.append([Signal(np.empty(0), np.empty(0), name=n, unit=u)
                                  for n, u in self.channels], common_timebase=True)  # fmt: skip
            self._mdf.save(self.dir / "plant.mf4", overwrite=True)
        except Exception as err:
            self.error = self.error or f"{type(err).__name__}: {err}"
        finally:
            self._mdf.close()

    def status(self) -> dict[str, Any]:
        """Counters for ``status`` and the summary."""
        return {"dir": str(self.dir), "samples": self.samples + self._n, "frames": self.frames,
                "error": self.error}  # fmt: skip


#: per-element and per-shaft signals of :class:`~bench_server.plant.ports.PlantOutputs`
_PER_ELEMENT = ("pressures_bar", "slip_rad_s", "element_torque_nm", "actuator_states")


def record_channels(
    signals: tuple[str, ...], elements: Sequence[str], shafts: Sequence[str]
) -> list[tuple[str, str]]:
    """MF4 channel names and units: one per scalar signal, one per element/shaft otherwise."""
    out = []
    for sig in signals:
        unit = unit_of(sig)
        if sig == "shaft_speeds_rad_s":
            out += [(f"{sig}.{n}", unit) for n in shafts]
        elif sig in _PER_ELEMENT:
            out += [(f"{sig}.{n}", unit) for n in elements]
        else:
            out.append((sig, unit))
    return out


def record_values(signals: tuple[str, ...], out: Any) -> list[float]:
    """One row of :func:`record_channels` values (actuator states S1..S4 as 1..4)."""
    row: list[float] = []
    for sig in signals:
        v = getattr(out, sig)
        if sig == "actuator_states":
            row += [float(s[1:]) for s in v]
        elif isinstance(v, tuple):
            row += v
        else:
            row.append(v)
    return row


#: the plant's inputs of a cycle, recorded beside its outputs (``[record] inputs``): what a
#: calibration replays (``bench-server fit``)
INPUT_SIGNALS = ("valve_command_ma", "input_torque_set_nm", "output_speed_set_rad_s",
                 "pump_on", "drives_enabled", "park_request")  # fmt: skip
_INPUT_UNITS = {"valve_command_ma": "mA", "input_torque_set_nm": "N*m",
                "output_speed_set_rad_s": "rad/s"}  # fmt: skip


def input_channels(elements: Sequence[str]) -> list[tuple[str, str]]:
    """MF4 channel names and units of the plant's inputs (one valve command per element)."""
    out = [(f"valve_command_ma.{n}", "mA") for n in elements]
    return out + [(s, _INPUT_UNITS.get(s, "")) for s in INPUT_SIGNALS[1:]]


def input_values(inputs: Any) -> list[float]:
    """One row of :func:`input_channels` values from a ``PlantInputs`` (flags as 0/1)."""
    return [*inputs.valve_command_ma, inputs.input_torque_set_nm,
            inputs.output_speed_set_rad_s, float(inputs.pump_on), float(inputs.drives_enabled),
            float(inputs.park_request)]  # fmt: skip


class RecordKind(Endpoint):
    """The ``record`` endpoint kind: plant signals every n-th cycle, the CAN traffic."""

    name = "record"
    status_path = ("record",)

    def __init__(self, ctx: EndpointContext) -> None:
        """Keep the configuration and the CAN endpoint to tap; files open in :meth:`open`."""
        self._cfg = ctx.cfg.record
        self._train = ctx.station.params.train
        self._can = ctx.opened.get("can")
        self.recorder: Recorder | None = None
        self._cycles = 0

    async def open(self) -> None:
        """Open the files; tap the CAN bus."""
        rc = self._cfg
        assert rc.dir is not None
        try:
            tr = self._train
            channels = record_channels(rc.signals, tr.element_names, tr.shaft_names)
            if rc.inputs:
                channels += input_channels(tr.element_names)
            self.recorder = Recorder(rc.dir, channels, rc.can)
        except OSError as err:
            raise ConfigError("configuration", "record.dir", str(err)) from err
        bus = getattr(self._can, "bus", None)
        if bus is not None and rc.can:
            bus.tap = self.recorder.frame

    def emit(self, station: Station, k: int) -> None:
        """Sample the plant every ``decimation``-th executed cycle."""
        rec, out = self.recorder, station.last
        if rec is not None and out is not None:
            if self._cycles % self._cfg.decimation == 0:
                row = record_values(self._cfg.signals, out)
                if self._cfg.inputs:  # the inputs that produced these outputs
                    row += input_values(station.inputs)
                rec.sample(out.t_s, row)
            self._cycles += 1

    def status(self) -> dict[str, Any] | None:
        """Files, samples, frames, the writer's error."""
        return self.recorder.status() if self.recorder is not None else None

    def describe(self) -> str:
        """Where and what."""
        rc = self._cfg
        can_files = "can.blf, can.asc" if self._can is not None and rc.can else "no CAN"
        return f"{rc.dir}: plant.mf4 (every {rc.decimation}. cycle), {can_files}"

    async def close(self) -> None:
        """Write complete files."""
        if self.recorder is not None:
            self.recorder.close()


def make(ctx: EndpointContext) -> RecordKind:
    """Registry factory of the ``record`` kind."""
    return RecordKind(ctx)
