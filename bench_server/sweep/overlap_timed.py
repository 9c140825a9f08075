"""The overlapping upshift timed by the procedure over CAN, in process (the paper's way)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench_server.ecu.uds.routines import OverlapShiftRoutine
from bench_server.sweep.overlap import OverlapUpshift
from bench_server.sweep.shift_params import ns

if TYPE_CHECKING:
    from bench_server.station import Station

#: the automation's cyclic command frames: every 10 ms, and at once on a change
COMMAND_PERIOD_S = 0.01
#: the timed procedure does what routine 0x0201 does, with the routine's own settings
SHIFT_BAR = OverlapShiftRoutine.shift_pressure_bar
ADJUST_S = OverlapShiftRoutine.adjust_delay_s
SYNC_TOLERANCE = OverlapShiftRoutine.sync_tolerance
SYNC_TIMEOUT_S = OverlapShiftRoutine.timeout_s
TIMED_OUT = "the TCU reported a command timeout (its safe state: zero pressure)"


@dataclass
class OverlapUpshiftTimed(OverlapUpshift):
    """The same shift timed by the procedure itself, as the paper's automation does.

    Instead of routine 0x0201 the procedure commands the element pressures over CAN (the
    station's EOL command frames, :func:`~bench_server.io.can_matrix.encode_command`, every
    10 ms and at once on a change), from ``begin`` on: t0 C2 at the routine's shift
    pressure, t0 + tau C1 released, synchronisation (the bench's speeds within the
    routine's tolerance of the to-gear's ratio) measured from its samples, 100 ms later the
    to-gear at ``hold_bar``; no synchronisation within the routine's 3 s is status 1.
    A TCU command timeout seen in the samples (the status frame's ``CmdTimeout``) makes the
    row an error.
    """

    procedure = "timed"
    _p: list[float] = field(default_factory=list)  # pressure commands, bar
    _version: int = 0  # of the command; every change is a new one
    _dirty: bool = False
    _next_send_ns: int = 0
    _counter: int = 0
    _msgs: list[tuple[str, int, list[tuple[str, str]]]] = field(default_factory=list)
    _arrived: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    _v_apply: int | None = None
    _v_release: int | None = None
    _release_ns: int = 0
    _released: bool = False
    _synced_ns: int | None = None
    _ending: bool = False
    _timed_out_seen: bool = False
    _tau: float | None = None

    def begin(self, s: Station) -> None:
        """Step 1, with the command frames taking over from the station's manual command."""
        mx: Any = s.matrix
        if mx is None:
            raise ValueError("the timed procedure needs the station's CAN matrix")
        groups: dict[str, tuple[int, list[tuple[str, str]]]] = {}
        for name, (msg, sig) in mx.rx_map.items():
            groups.setdefault(msg.name, (msg.frame_id, []))[1].append((name, sig.name))
        self._msgs = [(m, fid, sigs) for m, (fid, sigs) in groups.items()]
        self._p = [0.0] * len(s.params.train.element_names)
        super().begin(s)

    def _set(self, pressures: dict[int, float]) -> int:
        for k, v in pressures.items():
            self._p[k] = v
        self._version += 1
        self._dirty = True
        return self._version

    def _gear(self, s: Station, gear: str) -> None:
        els = s.params.train.gears[gear].elements
        hold = self.values["hold_bar"]
        names = s.params.train.element_names
        self._set({k: hold if n in els else 0.0 for k, n in enumerate(names)})

    def _signal(self, name: str, names: tuple[str, ...]) -> float:
        if name.startswith("pressure_bar."):
            return self._p[names.index(name.removeprefix("pressure_bar."))]
        return {"pump_enable": 1.0, "eol_mode": 1.0}.get(name, 0.0)

    def _commands(self, s: Station) -> None:
        from bench_server.io.can_matrix import encode_command

        now = ns(s.t_s)
        mx: Any = s.matrix
        if self._dirty or now >= self._next_send_ns:
            names = s.params.train.element_names
            for i, (msg, fid, sigs) in enumerate(self._msgs):
                values = {sig: self._signal(name, names) for name, sig in sigs}
                data = encode_command(mx, msg, values, self._counter)
                self.comm.can_link(i, fid).send(now, (fid, data, self._version))
            self._counter += 1
            self._next_send_ns = now + ns(COMMAND_PERIOD_S)
            self._dirty = False
        for i, (_msg, fid, _sigs) in enumerate(self._msgs):
            for fid_, data, version in self.comm.can_link(i, fid).due(now):
                s.receive(fid_, data)
                seen = self._arrived.setdefault(fid_, [])
                if not seen or version > seen[-1][0]:
                    seen.append((version, now))

    def _shift(self, s: Station) -> None:
        self._start_shift(s)
        self._v_apply = self._set({self._c[1]: SHIFT_BAR})
        self._release_ns = ns(s.t_s) + ns(self.values["tau_ms"] / 1000.0)
        self.tau_ms = self.values["tau_ms"]

    def _step(self, s: Station) -> None:
        if self.phase != "shift":
            return
        now, t0 = ns(s.t_s), ns(self.t_shift_s)
        if not self._released and now >= self._release_ns:
            self._v_release = self._set({self._c[0]: 0.0})
            self._released = True
        if self._synced_ns is not None and now >= self._synced_ns + ns(ADJUST_S):
            self.status, self.sync_ms = 0, round((self._synced_ns - t0) / 1e6)
        elif self._synced_ns is None and now - t0 > ns(SYNC_TIMEOUT_S):
            self.status, self.sync_ms = 1, 0xFFFF
        else:
            return
        self._gear(s, self.to_gear)
        self._ending = True

    def after_cycle(self, s: Station) -> None:
        """Step 4, and the end of the shift once the to-gear is commanded."""
        super().after_cycle(s)
        if self._ending and self.phase == "shift":
            self._ending = False
            self._enter("after", s.t_s)

    def _sample(self, s: Station, got: tuple[float, ...], timed_out: bool) -> None:
        self._timed_out_seen |= timed_out
        super()._sample(s, got, timed_out)
        if self.phase != "shift" or not self._released or self._synced_ns is not None:
            return
        _t, w_in, w_out, _p = got
        to = float(s.params.train.gears[self.to_gear].ratio)
        if abs(w_out) > 1.0 and abs(w_in / w_out - to) <= SYNC_TOLERANCE * abs(to):
            self._synced_ns = ns(s.t_s)

    def _first_arrival(self, element: int, version: int | None, s: Station) -> int | None:
        if version is None:
            return None
        mx: Any = s.matrix
        name = s.params.train.element_names[element]
        fid = mx.rx_map[f"pressure_bar.{name}"][0].frame_id
        return next((t for v, t in self._arrived.get(fid, []) if v >= version), None)

    def _tau_realised_ms(self) -> float | None:
        return self._tau

    def result(self, s: Station, index: int) -> dict[str, Any]:
        """Return the row, with the realised tau: from the apply's arrival to the release's."""
        if self._timed_out_seen and not self.error:
            self.error, self.comm_error = TIMED_OUT, True
        apply = self._first_arrival(self._c[1], self._v_apply, s)
        release = self._first_arrival(self._c[0], self._v_release, s)
        self._tau = None if apply is None or release is None else (release - apply) / 1e6
        return super().result(s, index)
