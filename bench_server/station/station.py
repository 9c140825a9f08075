"""The sans-I/O station: PLC, TCU, UDS, CAN matrix, process image and plant behind ports.

The station does no I/O and reads no clock: it is stepped a cycle at a time
(:meth:`Station.cycle`, or :meth:`Station.control` / :meth:`Station.finish` around a plant
step shared by many stations in a sweep) and its simulated time advances one cycle per step.
What comes in from endpoints goes through the in-ports, what goes out is read from the
out-ports:

========================  =========================================================
in-port                   what it takes
========================  =========================================================
:meth:`apply`             a control request (:mod:`bench_server.station.requests`)
:meth:`write`             a PLC command from a fieldbus (checked against its tag there)
:meth:`receive`           a CAN frame that is not ISO-TP (matrix command, or unknown)
:meth:`uds_request`       a UDS request payload; returns the immediate responses
========================  =========================================================

========================  =========================================================
out-port                  what it gives
========================  =========================================================
:meth:`tx_due`            the cyclic CAN frames due now (values of the last cycle)
:attr:`uds_out`           UDS responses the station sends by itself (pending, delayed)
:attr:`last`              the plant's outputs of the last cycle
:attr:`image`             the process image the fieldbus endpoints serve
:meth:`status`            the station's state (for ``status`` and the exit summary)
========================  =========================================================

Per cycle: frames out, what the endpoints drained, UDS timers, CAN, PLC, TCU, plant.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import PlantDivergedError
from bench_server.core.signals import InvalidValueError, UnknownSignalError
from bench_server.ecu.tcu import Tcu, TcuCommand
from bench_server.ecu.uds.server import UdsServer
from bench_server.plant.defects import SENSOR_KINDS, WHEEL_KINDS, Defect
from bench_server.plant.defects import apply as apply_defects
from bench_server.plant.ports import PlantInputs, PlantOutputs
from bench_server.plant.sensors import Sensing
from bench_server.plc.program import INPUT_NAMES, VALUE_NAMES, Fault, Mode, Plc, PlcInputs
from bench_server.station import audit, speeds, uds_routes
from bench_server.station.parts import PLC_ALIASES, plant_value_names
from bench_server.station.requests import InjectFault, Pause, Request, Reset, Resume, SetParam

if TYPE_CHECKING:
    from bench_server.core.image import ProcessImage
    from bench_server.station.parts import StationParts


class Station:
    """One bench and its unit under test, stepped cycle by cycle (see the module)."""

    def __init__(self, parts: StationParts) -> None:
        """Build the PLC, TCU and UDS server; put everything in the ``[start]`` state."""
        p, st = parts.params, parts.start
        self.parts = parts
        self.params = p
        self.plant = parts.plant
        self.catalog = parts.catalog
        self.matrix = parts.matrix
        self.image = parts.image
        self.start = st
        self.tcu = Tcu(parts.tcu)
        self.uds = UdsServer(self.tcu, parts.uds)
        self.routes = uds_routes.UdsRoutes(self.uds)  # which channel gets which response
        self.uds_out, self.uds_routed = self.routes.out, self.routes.routed
        self.paused = False
        self.last: PlantOutputs | None = None
        self.t_s = 0.0
        self.unknown_frames = 0
        self.defects: list[Defect] = []
        self._dropout: frozenset[str] = frozenset()
        names = p.train.element_names
        self._names = names
        self._rx_pressures = tuple(f"pressure_bar.{n}" for n in names)
        self._w_int = p.train.shaft_names.index(parts.intermediate_shaft)
        # the manual command source until CAN command frames arrive (no timeout before them)
        self.tcu.manual(TcuCommand(self.gear_pressures(st.gear), st.pump_on))
        self.plc = Plc(parts.plc, oil_c=p.effects.oil.initial_c)
        # the bench starts in the [start] state: powered, guard closed, drives as configured
        self.plc_in = PlcInputs(
            power_on=True,
            pump_on=st.pump_on,
            guard_closed=True,
            drives_enable=st.drives_enabled,
            input_torque_set_nm=st.input_torque_nm,
            output_speed_set_rad_s=st.output_speed_rad_s,
            oil_set_point_c=p.effects.oil.set_point_c,
        )
        self._oil_set = p.effects.oil.set_point_c
        po = self.plc.start(0.0, self.plc_in)
        self.inputs = PlantInputs(
            (0.0,) * len(names),
            po.pump_on,
            po.drives_enabled,
            po.input_torque_set_nm,
            po.output_speed_set_rad_s,
        )
        self.plant.reset(st.gear, st.output_speed_rad_s, st.hold_pressure_bar)
        self._good = p
        self.sensing = Sensing(parts.sensing, p.cycle_s) if parts.sensing is not None else None
        self.set_defects(list(parts.defects))
        if self.image is not None:
            self._bind_image(self.image)
        self.audit = audit.Trail(self)  # every command taken, every event raised (audit.py)

    def _bind_image(self, image: ProcessImage) -> None:
        """Resolve the image's tags once into accessors of the PLC and the plant."""
        self._image_inputs = [n for n in image.tags if n in INPUT_NAMES]
        self._image_values = [n for n in image.tags if n in VALUE_NAMES]
        measured = plant_value_names(self.params)
        self._image_plant = [(n, *measured[n]) for n in image.tags if n in measured]
        image.bind(
            [*self._image_values, *self._image_inputs, *(n for n, _, _ in self._image_plant)],
            self._image_values_now,
        )

    # -- in-ports ------------------------------------------------------------------------
    def apply(self, req: Request) -> dict[str, Any]:
        """Apply one control request; return the station's status.

        :raises ValueError: (a :class:`~bench_server.core.errors.BenchError`) naming what is
            wrong; nothing is changed then.
        """
        if isinstance(req, Pause):
            self.paused = True
        elif isinstance(req, Resume):
            self.paused = False
        elif isinstance(req, Reset):
            speed = self.catalog.get("output_speed_set_rad_s", ("plc",))
            speed.check(req.output_speed_rad_s, "output_speed_rad_s")
            pressures = self.gear_pressures(req.gear)
            self.plant.reset(req.gear, req.output_speed_rad_s, self.start.hold_pressure_bar)
            if self.sensing is not None:
                self.sensing.restart()
            self._set_command(pressures)
            self.write("output_speed_set_rad_s", req.output_speed_rad_s)  # in the audit too
            self.plc.speed_sp = req.output_speed_rad_s if self.plc.drives_on else 0.0
            self.inputs = replace(self.inputs, output_speed_set_rad_s=self.plc.speed_sp)
        elif isinstance(req, SetParam):
            self.set_param(req.name, req.value)
        elif isinstance(req, InjectFault):
            if req.fault == "none":  # the good unit again
                self.set_defects([])
            else:
                new = Defect(req.fault, req.element or "", req.value)
                keep = [d for d in self.defects if (d.kind, d.element) != (new.kind, new.element)]
                self.set_defects([*keep, new])
        return self.status()

    def set_param(self, name: str, value: object) -> None:
        """Set one command by name, checked against the signal catalog.

        Names: a PLC command as ``plc.<command>`` (or the aliases ``input_torque_nm``,
        ``output_speed_rad_s``, ``pump_on``, ``drives_enabled``), ``gear`` (a gear or
        ``none``), ``pressure_bar.<element>`` (a TCU pressure command), ``park_request``
        (the TCU's park command: P or not P).

        :raises InvalidValueError: naming the signal and its range (the fieldbus refuses the same).
        :raises UnknownSignalError: listing the settable names.
        """
        plc_name = PLC_ALIASES.get(name, name.removeprefix("plc."))
        if plc_name in INPUT_NAMES and (name.startswith("plc.") or name in PLC_ALIASES):
            sig = self.catalog.get(plc_name, ("plc",))
            self.write(plc_name, float(sig.check(value, name)))
            return
        if name == "gear":
            gear = self.catalog.get("gear", ("tcu.command",)).check(value)
            self._set_command(self.gear_pressures(None if gear == "none" else str(gear)))
            return
        if name == "park_request":
            park = bool(self.catalog.get(name, ("tcu.command",)).check(value))
            cur = self.tcu.command or TcuCommand((0.0,) * len(self._names))
            self.tcu.manual(replace(cur, park_request=park))
            return
        if name.startswith("pressure_bar."):
            if name not in self._rx_pressures:
                el = name.split(".", 1)[1]
                raise UnknownSignalError(
                    f"unknown element {el!r}; elements: {', '.join(self._names)}"
                )
            v = float(self.catalog.get(name, ("tcu.command",)).check(value))
            cmd = self.tcu.command
            pressures = list(cmd.pressure_bar if cmd else (0.0,) * len(self._names))
            pressures[self._rx_pressures.index(name)] = v
            self._set_command(tuple(pressures))
            return
        raise UnknownSignalError(
            f"unknown parameter {name!r}; settable: input_torque_nm, output_speed_rad_s, "
            "pump_on, drives_enabled, gear, pressure_bar.<element>, park_request, "
            f"plc.<{'|'.join(INPUT_NAMES)}>"
        )

    def write(self, name: str, value: float, source: str = "control") -> None:
        """Apply one PLC command (fieldbus ``source`` or control: checked before)."""
        kind = PlcInputs.__dataclass_fields__[name].type
        v: float | int | bool = (
            value != 0.0 if kind == "bool" else int(value) if kind == "int" else float(value)
        )
        setattr(self.plc_in, name, v)
        self.audit.write(self.t_s, source, name, v)

    def receive(self, can_id: int, data: bytes, extended: bool = False) -> None:
        """Take one CAN frame that is not ISO-TP: a matrix command, or an unknown frame."""
        mx = self.matrix
        if not extended and mx is not None and can_id in mx.rx_ids:
            mx.receive_frame(can_id, data, self.t_s)
        else:
            self.unknown_frames += 1

    def uds_request(self, payload: bytes, channel: str = uds_routes.CAN) -> list[bytes]:
        """Answer one UDS request from ``channel`` now; return the responses (uds_routes)."""
        return self.audit.uds(self.t_s, payload, self.routes.request(payload, self.t_s, channel))

    def set_defects(self, defects: list[Defect]) -> None:
        """Make the unit under test the good one with ``defects`` (replacing earlier ones).

        :raises ValueError: naming the bad kind, element, sensor or factor.
        """
        checked = [d.checked(self._names) for d in defects]
        params = apply_defects(self._good, checked)
        element_defects = any(d.kind not in SENSOR_KINDS for d in checked)
        if self.sensing is None and any(d.kind in WHEEL_KINDS for d in checked):
            raise InvalidValueError("sensor_missing_tooth and sensor_wrong_teeth need [sensors] on")
        if hasattr(self.plant, "set_params"):
            self.plant.set_params(params)
        elif element_defects:
            raise InvalidValueError("this plant cannot take element defects")
        self.defects = checked
        self._dropout = frozenset(d.element for d in checked if d.kind == "speed_sensor_dropout")
        if self.sensing is not None:
            self.sensing.set_defects(checked)

    # -- out-ports -----------------------------------------------------------------------
    def tx_due(self) -> list[tuple[int, bytes]]:
        """Return the cyclic CAN frames due at this cycle, with the values of the previous one."""
        if self.matrix is None:
            return []
        status: dict[str, float] = {}

        def value(name: str) -> float:  # built only in cycles that send a frame
            if not status:
                status.update(self.tcu.status(self._w_int, int(self.uds.session)))
            return status[name]

        return list(self.matrix.due(self.t_s, value))

    def plc_state(self) -> tuple[Mode, Fault]:
        """Return the PLC's mode and fault."""
        return self.plc.mode, self.plc.fault

    def status(self) -> dict[str, Any]:
        """Return the station's part of the ``status`` reply."""
        out, names = self.last, self._names
        return {
            "state": "paused" if self.paused else "running",
            "sim_time_s": out.t_s if out else 0.0,
            "inputs": {
                "pressure_command_bar": dict(zip(names, self.tcu.commanded_bar(), strict=True)),
                "valve_command_ma": dict(zip(names, self.inputs.valve_command_ma, strict=True)),
                "pump_on": self.inputs.pump_on,
                "drives_enabled": self.inputs.drives_enabled,
                "input_torque_nm": self.inputs.input_torque_set_nm,
                "output_speed_rad_s": self.inputs.output_speed_set_rad_s,
                "park_request": self.inputs.park_request,
            },
            "plc": {
                "mode": self.plc.mode.name,
                "fault": self.plc.fault.name,
                "status_word": self.plc.status_word(self.plc_in, self._plc_view(out)),
                "oil_temperature_c": self.plc.oil_c,
                "heartbeat_watched": self.plc.watching,
                "heartbeat_age_s": self.plc.heartbeat_age_s,
                "commands": vars(self.plc_in).copy(),
            },
            "uut": {
                "defects": [
                    {"kind": d.kind, "element": d.element, "factor": d.factor} for d in self.defects
                ]
            },
            "tcu": {
                "gear": self.tcu.gear,
                "command_timed_out": self.tcu.timed_out,
                "session": int(self.uds.session),
                "unlocked": self.uds.unlocked,
                "dtcs": {f"{c:06X}": st for c, st in self.tcu.dtcs.matching(0xFF)},
            },
            "w_in_rad_s": out.w_in_rad_s if out else 0.0,
            "w_out_rad_s": out.w_out_rad_s if out else 0.0,
            "park_state": out.park_state if out else "out",
        }

    # -- the cycle -----------------------------------------------------------------------
    def cycle(self, k: int) -> None:
        """One whole cycle after the endpoints have drained in: control, plant, finish."""
        self.control()
        if not self.paused:
            self.plant_done(self.plant.step(self.inputs), k)
        self.finish()

    def control(self) -> None:
        """First half of a cycle: everything up to the plant's inputs (:attr:`inputs`).

        A sweep steps many stations' plants at once between :meth:`control` and
        :meth:`finish`; :meth:`cycle` is the two halves around one plant step.
        """
        t = self.t_s
        tcu_view = self._tcu_view(self.last)
        self.routes.poll(t, tcu_view)
        command = None
        if self.matrix is not None:
            values = self.matrix.command(t)
            if values is not None:
                command = TcuCommand(
                    tuple(values[n] for n in self._rx_pressures),
                    bool(values.get("pump_enable", 1.0)),
                    int(values.get("eol_mode", 1.0)),
                    bool(values.get("park_request", 0.0)),
                )
        po = self.plc.scan(t, self.plc_in, view := self._plc_view(self.last))
        if self.plc_in.oil_set_point_c != self._oil_set:  # the bench's oil conditioning
            self._oil_set = self.plc_in.oil_set_point_c
            self.plant.set_oil_set_point(self._oil_set)
        valves, pump = self.tcu.step(t, command, tcu_view)
        self.audit.step(t, values if self.matrix is not None else None, view)
        self.inputs = PlantInputs(
            valves,
            pump and po.pump_on,
            po.drives_enabled,
            po.input_torque_set_nm,
            po.output_speed_set_rad_s,
            self.tcu.park_request(),
        )

    def plant_done(self, out: PlantOutputs, k: int) -> None:
        """Take the plant's outputs of cycle ``k``.

        :raises PlantDivergedError: if the state is not finite.
        """
        if not (math.isfinite(out.w_in_rad_s) and math.isfinite(out.w_out_rad_s)):
            raise PlantDivergedError(f"plant state not finite in cycle {k}")
        if self.sensing is not None:
            w_in, w_out = out.w_in_rad_s, out.w_out_rad_s
            w = (w_in, w_out, out.shaft_speeds_rad_s[self._w_int], w_in, w_out)
            self.sensing.update(w, self.t_s + self.params.cycle_s)
        self.last = out

    def finish(self) -> None:
        """Second half of a cycle, after the plant step: the image is stale, time advances."""
        if self.image is not None:
            self.image.invalidate()  # encoded on the next fieldbus read, if any
        self.t_s += self.params.cycle_s

    # -- helpers -------------------------------------------------------------------------
    def gear_pressures(self, gear: str | None) -> tuple[float, ...]:
        """Return the pressure commands that engage ``gear`` at the hold pressure (None: all 0)."""
        if gear is None:
            return (0.0,) * len(self._names)
        gears = self.params.train.gears
        if gear not in gears:
            raise InvalidValueError(f"unknown gear {gear!r}; gears: {', '.join(gears)}")
        els = gears[gear].elements
        return tuple(self.start.hold_pressure_bar if n in els else 0.0 for n in self._names)

    def _set_command(self, pressures: tuple[float, ...]) -> None:
        cur = self.tcu.command or TcuCommand((0.0,) * len(self._names))
        self.tcu.manual(TcuCommand(pressures, cur.pump_enable, cur.eol_mode, cur.park_request))

    def _tcu_view(self, out: PlantOutputs | None) -> PlantOutputs | None:
        """Return what the transmission's own speed sensors tell the TCU (dropouts read 0)."""
        if out is None:
            return out
        if self.sensing is not None:
            w_in, w_out, w_i = self.sensing.values[:3]
            return speeds.with_speeds(out, self.params.train, self._w_int, w_in, w_out, w_i)
        if not self._dropout:
            return out
        return speeds.dropout_view(out, self.params.train, self._w_int, self._dropout)

    def _plc_view(self, out: PlantOutputs | None) -> PlantOutputs | None:
        """Return what the PLC reads: the dyno encoders' speeds with ``[sensors]`` on."""
        if out is None or self.sensing is None:
            return out
        return speeds.encoder_view(out, *self.sensing.values[3:])

    def _image_values_now(self) -> list[float]:
        """Return the process image's values (asked lazily by the first read after a cycle)."""
        vals = self.plc.values(self.plc_in, self._plc_view(self.last))
        res = [vals[n] for n in self._image_values]
        res += [float(getattr(self.plc_in, n)) for n in self._image_inputs]
        out = self.last
        for _, attr, i in self._image_plant:
            v: Any = getattr(out, attr) if out is not None else 0.0
            res.append(float(v[i] if i >= 0 and out is not None else v))
        return res
