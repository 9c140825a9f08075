"""Long-running UDS routines, stepped every cycle by the UDS server's ``poll``.

0x0201 overlap upshift (:class:`OverlapShiftRoutine`), 0x0202 return-spring plateau
(:class:`PlateauRoutine`), 0x0203 park lock test (:class:`ParkRoutine`).

**0x0201 overlapping upshift** (paper section 3), option record
``from_gear (1 byte, 10 = R) | to_gear | tau_ms (uint16)``: the TCU takes over the element
pressures (IO overrides), applies the on-coming element C2 at ``shift_pressure_bar``, sleeps
tau, releases the off-going element C1, waits for synchronisation (``|R_T - R_to|`` below
``sync_tolerance`` of ``R_to``), then ``adjust_delay_s`` later raises C2 to
``hold_pressure_bar``.  Result record: ``status (0 ok, 1 no synchronisation within
timeout_s) | sync_time_ms (uint16, from the C2 command; FFFF if none) | tau_ms (uint16)``.
The elements stay overridden in the new gear until control is returned (0x2F 00) or the
session ends.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from bench_server.core.errors import BenchError
from bench_server.ecu.uds.codes import Nrc
from bench_server.plant.ports import PARK_STATE_NAMES

if TYPE_CHECKING:
    from collections.abc import Callable

    from bench_server.ecu.tcu import Tcu
    from bench_server.plant.ports import PlantOutputs


class RoutineError(BenchError):
    """A routine cannot start; carries the NRC to answer with."""

    def __init__(self, nrc: Nrc, reason: str) -> None:
        super().__init__(reason)
        self.nrc = nrc


def gear_name(code: int) -> str:
    """Gear byte of the option record -> gear name."""
    return "R" if code == 10 else str(code)


@dataclass
class OverlapShiftRoutine:
    """State of one running overlap shift."""

    tcu: Tcu
    c1: str
    c2: str
    to_ratio: float
    tau_s: float
    t0_s: float
    shift_pressure_bar: float = 6.0
    hold_pressure_bar: float = 12.0
    adjust_delay_s: float = 0.1
    sync_tolerance: float = 0.005
    timeout_s: float = 3.0
    released: bool = False
    synced_s: float | None = None
    on_done: Callable[[bytes], bytes] = field(default=lambda record: record)

    @classmethod
    def start(cls, tcu: Tcu, options: bytes, now_s: float) -> OverlapShiftRoutine:
        """Check the options and the TCU's state; take over the element pressures.

        :raises RoutineError: 0x13 bad length, 0x31 unknown gears or not a single swap,
            0x22 the TCU is not in the from-gear.
        """
        if len(options) != 4:
            raise RoutineError(Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT, "4 option bytes")
        frm, to = gear_name(options[0]), gear_name(options[1])
        (tau_ms,) = struct.unpack(">H", options[2:4])
        gears = tcu.p.gears
        if frm not in gears or to not in gears:
            raise RoutineError(Nrc.REQUEST_OUT_OF_RANGE, "unknown gear")
        off, on = set(gears[frm]) - set(gears[to]), set(gears[to]) - set(gears[frm])
        if len(off) != 1 or len(on) != 1 or tau_ms > 5000:
            raise RoutineError(Nrc.REQUEST_OUT_OF_RANGE, "not a single-swap shift or tau > 5 s")
        if tcu.gear != frm:
            raise RoutineError(Nrc.CONDITIONS_NOT_CORRECT, f"not in gear {frm} (in {tcu.gear})")
        r = cls(tcu, off.pop(), on.pop(), tcu.p.ratios[to], tau_ms / 1000.0, now_s)
        for name in tcu.p.elements:
            tcu.overrides[name] = r.hold_pressure_bar if name in gears[frm] else 0.0
        tcu.overrides[r.c2] = r.shift_pressure_bar
        return r

    def step(self, now_s: float, plant: PlantOutputs | None) -> bytes | None:
        """Advance; return the final positive response when done."""
        t = now_s - self.t0_s
        ov = self.tcu.overrides
        if not self.released and t >= self.tau_s:
            ov[self.c1] = 0.0
            self.released = True
        if self.synced_s is None and plant is not None and abs(plant.w_out_rad_s) > 1.0:
            ratio = plant.w_in_rad_s / plant.w_out_rad_s
            if self.released and abs(ratio - self.to_ratio) <= self.sync_tolerance * abs(
                self.to_ratio
            ):
                self.synced_s = t
        if self.synced_s is not None and t >= self.synced_s + self.adjust_delay_s:
            ov[self.c2] = self.hold_pressure_bar
            record = struct.pack(">BHH", 0, round(self.synced_s * 1000), round(self.tau_s * 1000))
            return self.on_done(record)
        if t > self.timeout_s:
            record = struct.pack(">BHH", 1, 0xFFFF, round(self.tau_s * 1000))
            return self.on_done(record)
        return None


@dataclass
class PlateauRoutine:
    """**0x0202 return-spring plateau measurement** of one element (paper 2.1).

    Option record: ``element index (1 byte)``.  The TCU ramps the element's pressure command
    from 0 to ``top_bar`` at ``rate_bar_s``, holds, ramps back to 0 and waits ``settle_s``.
    The apply plateau is where the measured pressure lags the rising command by more than
    ``gap_bar`` *and* moves slower than half the ramp rate (the plunger strokes against the
    return spring; a plain PT2 lag follows the ramp at its rate); the release plateau is the
    same above the falling command.  Level = mean pressure, slope = least-squares slope.
    Result: ``status (0 ok, 1 no plateau) | apply level mbar (u16) | apply slope mbar/s
    (i16) | release level mbar (u16) | release slope mbar/s (i16)``.
    """

    tcu: Tcu
    element: str
    t0_s: float
    top_bar: float = 3.0
    rate_bar_s: float = 2.0
    hold_s: float = 0.25
    settle_s: float = 0.5
    gap_bar: float = 0.3
    floor_bar: float = 0.5
    _prev: tuple[float, float] | None = None
    up: list[tuple[float, float]] = field(default_factory=list)
    down: list[tuple[float, float]] = field(default_factory=list)
    on_done: Callable[[bytes], bytes] = field(default=lambda record: record)

    @classmethod
    def start(cls, tcu: Tcu, options: bytes, now_s: float) -> PlateauRoutine:
        """Check the option record; take over the element's pressure.

        :raises RoutineError: 0x13 bad length, 0x31 no such element.
        """
        if len(options) != 1:
            raise RoutineError(Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT, "1 option byte")
        if options[0] >= len(tcu.p.elements):
            raise RoutineError(Nrc.REQUEST_OUT_OF_RANGE, "no such element")
        r = cls(tcu, tcu.p.elements[options[0]], now_s)
        tcu.overrides[r.element] = 0.0
        return r

    def _command(self, t: float) -> float:
        ramp = self.top_bar / self.rate_bar_s
        if t < ramp:
            return self.rate_bar_s * t
        if t < ramp + self.hold_s:
            return self.top_bar
        return max(0.0, self.top_bar - self.rate_bar_s * (t - ramp - self.hold_s))

    @staticmethod
    def _fit(samples: list[tuple[float, float]]) -> tuple[float, float]:
        n = len(samples)
        mt = sum(t for t, _ in samples) / n
        mp = sum(p for _, p in samples) / n
        var = sum((t - mt) ** 2 for t, _ in samples)
        slope = sum((t - mt) * (p - mp) for t, p in samples) / var if var > 0 else 0.0
        return mp, slope

    def step(self, now_s: float, plant: PlantOutputs | None) -> bytes | None:
        """Advance; return the final positive response when done."""
        t = now_s - self.t0_s
        cmd = self._command(t)
        k = self.tcu.p.elements.index(self.element)
        if plant is not None:
            p = plant.pressures_bar[k]
            prev_cmd = self.tcu.overrides.get(self.element, 0.0)
            slow = False
            if self._prev is not None and t > self._prev[0]:
                slow = abs(p - self._prev[1]) / (t - self._prev[0]) < 0.5 * self.rate_bar_s
            self._prev = (t, p)
            rising = t < self.top_bar / self.rate_bar_s
            if slow and p > self.floor_bar:
                if rising and prev_cmd - p > self.gap_bar:
                    self.up.append((t, p))
                elif not rising and p - prev_cmd > self.gap_bar:
                    self.down.append((t, p))
        self.tcu.overrides[self.element] = cmd
        total = 2 * self.top_bar / self.rate_bar_s + self.hold_s + self.settle_s
        if t < total:
            return None
        self.tcu.overrides.pop(self.element, None)
        if len(self.up) < 5 or len(self.down) < 5:
            return self.on_done(struct.pack(">BHhHh", 1, 0, 0, 0, 0))
        (la, sa), (lr, sr) = self._fit(self.up), self._fit(self.down)
        return self.on_done(
            struct.pack(
                ">BHhHh", 0, round(la * 1000), round(sa * 1000), round(lr * 1000), round(sr * 1000)
            )
        )


@dataclass
class ParkRoutine:
    """**0x0203 park lock test**: command P or not P and report what the pawl did.

    Option record: ``request (1 byte: 1 = P, 0 = not P) | timeout_ms (uint16, 1..10000)``.
    The TCU takes over the park command (:attr:`Tcu.park_override`, kept until the session
    ends) and waits until the pawl is seated (P) or out (not P), at most ``timeout_ms``.
    Result: ``status (0 done, 1 timeout) | engaged (1/0) | pawl state (0 out, 1 tip, 2 drop,
    3 engaged) | ratchet events during the routine (uint16) | time_ms (uint16) | park torque
    (int16, N*m, at the end)``.  A release under too much load times out with engaged 1.
    """

    tcu: Tcu
    request: bool
    timeout_s: float
    t0_s: float
    ratchets0: int | None = None
    on_done: Callable[[bytes], bytes] = field(default=lambda record: record)

    @classmethod
    def start(cls, tcu: Tcu, options: bytes, now_s: float) -> ParkRoutine:
        """Check the option record; take over the park command.

        :raises RoutineError: 0x13 bad length, 0x31 request not 0/1 or timeout out of range.
        """
        if len(options) != 3:
            raise RoutineError(Nrc.INCORRECT_MESSAGE_LENGTH_OR_INVALID_FORMAT, "3 option bytes")
        (timeout_ms,) = struct.unpack(">H", options[1:3])
        if options[0] > 1 or not 1 <= timeout_ms <= 10_000:
            raise RoutineError(Nrc.REQUEST_OUT_OF_RANGE, "request 0/1, timeout 1..10000 ms")
        tcu.park_override = bool(options[0])
        return cls(tcu, bool(options[0]), timeout_ms / 1000.0, now_s)

    def step(self, now_s: float, plant: PlantOutputs | None) -> bytes | None:
        """Advance; return the final positive response when done."""
        if plant is None:
            return None
        if self.ratchets0 is None:
            self.ratchets0 = plant.park_ratchet_count
        t = now_s - self.t0_s
        done = plant.park_engaged if self.request else plant.park_state == "out"
        if not done and t < self.timeout_s:
            return None
        record = struct.pack(
            ">BBBHHh",
            0 if done else 1,
            int(plant.park_engaged),
            PARK_STATE_NAMES.index(plant.park_state),
            min(plant.park_ratchet_count - self.ratchets0, 0xFFFF),
            min(round(t * 1000), 0xFFFF),
            max(-0x8000, min(0x7FFF, round(plant.park_torque_nm))),
        )
        return self.on_done(record)
