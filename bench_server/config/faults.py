"""Communication faults: the ``[faults]`` section and the fault schedule file (TOML).

A fault schedule is a list of ``[[fault]]`` tables and a ``seed``::

    seed = 7
    [[fault]]
    name = "slow plc"                 # optional; default "<endpoint>.<kind>[.<n>]"
    endpoint = "modbus"               # modbus | opcua | s7 | socketcand | can | uds
    kind = "delay"                    # see KINDS for what each endpoint has
    direction = "to_client"           # to_client (bench -> automation) | to_bench | both
    delay_ms = 5.0
    jitter = "uniform"                # none | uniform | normal | histogram
    jitter_ms = 2.0
    start_s = 10.0                    # simulated seconds since the first cycle
    duration_s = 20.0                 # or stop_s = 30.0, or until = "plc_mode = FAULT"
    # when = "gear = 4"               # start at the first cycle (>= start_s) this holds

Every field is checked when the server starts; an error names the file, the field
(``fault.<i>.<name>``) and the reason.  Triggers are ``SIGNAL OP VALUE`` with OP one of
``= == != < <= > >=`` over the signals of :data:`SIGNALS`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from bench_server.core.errors import BenchValueError, ConfigError
from bench_server.plc.program import Fault, Mode

if TYPE_CHECKING:
    from collections.abc import Iterable

ENDPOINTS = ("modbus", "opcua", "s7", "socketcand", "can", "uds")
_TCP = ("delay", "loss", "stall", "close", "reset", "refuse", "bandwidth")
#: the kinds of fault each endpoint has
KINDS: dict[str, tuple[str, ...]] = {
    "modbus": _TCP,
    "opcua": _TCP,
    "s7": _TCP,
    "socketcand": _TCP,
    "can": (
        "drop",
        "delay",
        "duplicate",
        "corrupt_crc",
        "freeze_counter",
        "skip_counter",
        "wrong_dlc",
        "bus_off",
        "babble",
    ),
    "uds": ("delay", "loss"),
}
#: kinds that act on each message with a probability
PROBABILISTIC = ("loss", "drop", "duplicate", "corrupt_crc", "freeze_counter", "skip_counter",
                 "wrong_dlc")  # fmt: skip
#: kinds that have no direction (they act on the connection, the listener or the bus)
UNDIRECTED = ("close", "reset", "refuse", "bus_off", "babble", "stall")

#: trigger signals: name -> the values it may be compared with (None: a number)
SIGNALS: dict[str, tuple[str, ...] | None] = {
    "t_s": None,
    "gear": None,  # a gear name, or ? (none or unknown); checked against the transmission
    "plc_mode": tuple(m.name for m in Mode),
    "plc_fault": tuple(f.name for f in Fault),
    "uds_session": None,
    "w_in_rad_s": None,
    "w_out_rad_s": None,
    "oil_temperature_c": None,
    "park_state": ("out", "tip", "drop", "engaged"),
    "tcu_timed_out": None,
}
_TRIGGER = re.compile(r"^\s*([a-z_]+)\s*(==|!=|<=|>=|=|<|>)\s*(\S+)\s*$")


def parse_trigger(text: str) -> tuple[str, str, str | float]:
    """Return ``(signal, operator, value)`` of a trigger expression.

    :raises BenchValueError: naming what is wrong (syntax, signal, operator, value).
    """
    m = _TRIGGER.match(text)
    if m is None:
        raise BenchValueError(f"{text!r} is not 'SIGNAL OP VALUE' (OP one of = != < <= > >=)")
    sig, op, raw = m.group(1), m.group(2), m.group(3)
    if sig not in SIGNALS:
        raise BenchValueError(f"unknown trigger signal {sig!r}; signals: {', '.join(SIGNALS)}")
    op = "==" if op == "=" else op
    names = SIGNALS[sig]
    if names is not None:
        if raw not in names:
            raise BenchValueError(f"{sig} is one of {', '.join(names)}, not {raw!r}")
        if op not in ("==", "!="):
            raise BenchValueError(f"{sig} can only be compared with = or !=")
        return sig, op, raw
    if sig == "gear":
        if op not in ("==", "!="):
            raise BenchValueError("gear can only be compared with = or !=")
        return sig, op, raw
    try:
        return sig, op, float(raw)
    except ValueError:
        raise BenchValueError(f"{sig} is compared with a number, not {raw!r}") from None


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class HistogramConfig(_Model):
    """A measured delay histogram: bin edges (ms, ascending) and counts per bin."""

    edges_ms: list[float] = Field(min_length=2)
    counts: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _shape(self) -> Self:
        if len(self.edges_ms) != len(self.counts) + 1:
            raise BenchValueError("edges_ms needs one more value than counts")
        if any(b <= a for a, b in zip(self.edges_ms, self.edges_ms[1:], strict=False)):
            raise BenchValueError("edges_ms must be strictly ascending")
        if min(self.counts) < 0 or sum(self.counts) <= 0:
            raise BenchValueError("counts must be >= 0 and not all zero")
        return self


class BurstConfig(_Model):
    """Gilbert-Elliott bursts: transition probabilities and the loss in each state."""

    p_gb: float = Field(ge=0.0, le=1.0, description="good -> bad per message")
    p_bg: float = Field(gt=0.0, le=1.0, description="bad -> good per message")
    loss_good: float = Field(0.0, ge=0.0, le=1.0, description="loss probability when good")
    loss_bad: float = Field(1.0, ge=0.0, le=1.0, description="loss probability when bad")


class FaultConfig(_Model):
    """One impairment of one endpoint, with its time or trigger."""

    name: str | None = Field(None, min_length=1, max_length=64)
    endpoint: Literal["modbus", "opcua", "s7", "socketcand", "can", "uds"]
    kind: str
    direction: Literal["to_client", "to_bench", "both"] = "to_client"
    start_s: float = Field(0.0, ge=0.0, description="not before this simulated time")
    stop_s: float | None = Field(None, gt=0.0, description="end at this simulated time")
    duration_s: float | None = Field(None, gt=0.0, description="end this long after the start")
    when: str | None = Field(None, description="start trigger, e.g. 'gear = 4'")
    until: str | None = Field(None, description="end trigger, e.g. 'plc_mode = FAULT'")
    delay_ms: float = Field(0.0, ge=0.0, le=60_000.0)
    jitter: Literal["none", "uniform", "normal", "histogram"] = "none"
    jitter_ms: float = Field(0.0, ge=0.0, le=60_000.0)
    histogram: HistogramConfig | None = None
    probability: float = Field(1.0, ge=0.0, le=1.0, description="per request / frame")
    burst: BurstConfig | None = None
    frame_ids: list[int] | None = Field(None, description="CAN ids it acts on; default all")
    after_requests: int | None = Field(None, ge=1, description="close/reset after N requests")
    bytes_per_s: float | None = Field(None, gt=0.0, description="bandwidth limit")
    dlc: int = Field(4, ge=0, le=8, description="wrong_dlc: the DLC sent")
    load: float = Field(0.5, gt=0.0, le=1.0, description="babble: bus load of the node")
    babble_id: int = Field(0x000, ge=0, le=0x7FF, description="babble: its CAN id")
    bitrate: int = Field(500_000, ge=10_000, le=1_000_000, description="babble: bus bit rate")

    @field_validator("when", "until")
    @classmethod
    def _trigger(cls, v: str | None) -> str | None:
        if v is not None:
            parse_trigger(v)
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        kinds = KINDS[self.endpoint]
        if self.kind not in kinds:
            raise BenchValueError(
                f"{self.endpoint} has no fault kind {self.kind!r}; kinds: {', '.join(kinds)}"
            )
        if self.stop_s is not None and self.duration_s is not None:
            raise BenchValueError("give stop_s or duration_s, not both")
        if self.stop_s is not None and self.stop_s <= self.start_s:
            raise BenchValueError(f"stop_s ({self.stop_s}) must be after start_s")
        if self.jitter == "histogram" and self.histogram is None:
            raise BenchValueError("jitter = 'histogram' needs a [fault.histogram] table")
        if self.kind == "delay" and self.delay_ms == 0.0 and self.jitter == "none":
            raise BenchValueError("a delay needs delay_ms > 0 or a jitter")
        if self.kind == "bandwidth" and self.bytes_per_s is None:
            raise BenchValueError("a bandwidth fault needs bytes_per_s")
        if self.frame_ids is not None:
            if self.endpoint != "can":
                raise BenchValueError("frame_ids only apply to the can endpoint")
            if any(not 0 <= f <= 0x1FFFFFFF for f in self.frame_ids):
                raise BenchValueError("frame_ids are CAN ids (0 .. 0x1FFFFFFF)")
        if self.after_requests is not None and self.kind not in ("close", "reset"):
            raise BenchValueError("after_requests only applies to close and reset")
        if self.burst is not None and self.kind not in ("loss", "drop"):
            raise BenchValueError("burst only applies to loss and drop")
        return self

    @property
    def label(self) -> str:
        """The fault's name, or ``<endpoint>.<kind>``."""
        return self.name or f"{self.endpoint}.{self.kind}"


class FaultFile(_Model):
    """A fault schedule: a seed and the faults."""

    seed: int = Field(0, ge=0, le=2**63 - 1)
    fault: list[FaultConfig] = Field(default_factory=list)


class FaultsConfig(_Model):
    """The ``[faults]`` section: the communication-fault layer and its schedule."""

    enabled: bool = Field(
        True, description="put the fault layer in front of the endpoints (live injection)"
    )
    file: str | None = Field(None, description="fault schedule (TOML) applied from the start")
    seed: int | None = Field(None, ge=0, description="overrides the schedule's seed")


def fault_error(source: str, err: ValidationError, prefix: str = "") -> ConfigError:
    """Return the :class:`ConfigError` of the first error of a fault model."""
    first = err.errors()[0]
    field = ".".join(str(p) for p in first["loc"])
    msg = str(first["msg"]).removeprefix("Value error, ")
    if first.get("type") not in ("missing", "extra_forbidden") and "input" in first:
        inp = first["input"]
        if not isinstance(inp, dict):
            msg += f" (got {inp!r})"
    return ConfigError(source, ".".join(p for p in (prefix, field) if p), msg)


def load_fault_file(path: str | Path) -> FaultFile:
    """Read and check a fault schedule.

    :raises ConfigError: naming the file, the field and the reason.
    """
    from bench_server.config.loader import read_toml

    data = read_toml(Path(path))
    try:
        ff = FaultFile.model_validate(data)
    except ValidationError as err:
        raise fault_error(str(path), err) from err
    names = [f.label for f in ff.fault]
    for i, n in enumerate(names):
        if n in names[:i] and ff.fault[i].name is not None:
            raise ConfigError(str(path), f"fault.{i}.name", f"{n!r} is used twice")
    return ff


def endpoints_on(cfg: Any) -> dict[str, bool]:
    """Which fault endpoints the configuration ``cfg`` switches on."""
    return {
        "modbus": cfg.modbus.enabled,
        "opcua": cfg.opcua.enabled,
        "s7": cfg.s7.enabled,
        "socketcand": cfg.can.enabled and cfg.socketcand.enabled,
        "can": cfg.can.enabled,
        "uds": cfg.can.enabled,
    }


def load_schedule(
    cfg: Any, gears: Iterable[str], config_path: str | None
) -> tuple[list[FaultConfig], int]:
    """Return the run's scheduled faults and seed from ``cfg.faults`` (none without a file).

    A relative ``faults.file`` is relative to the configuration file (``--faults`` makes the
    option's path absolute first).

    :raises ConfigError: naming the schedule file, the fault's field and the reason.
    """
    fc = cfg.faults
    faults: list[FaultConfig] = []
    seed = 0
    if fc.file is not None:
        path = Path(fc.file)
        if not path.is_absolute() and config_path is not None:
            path = Path(config_path).parent / path
        ff = load_fault_file(path)
        check_endpoints(ff, endpoints_on(cfg), str(path))
        names = {*gears, "?", "none"}
        for i, f in enumerate(ff.fault):
            for key in ("when", "until"):
                expr = getattr(f, key)
                t = parse_trigger(expr) if expr is not None else None
                if t is not None and t[0] == "gear" and t[2] not in names:
                    raise ConfigError(
                        str(path), f"fault.{i}.{key}",
                        f"no gear {t[2]!r}; gears: {', '.join(sorted(names))}",
                    )  # fmt: skip
        faults, seed = list(ff.fault), ff.seed
    return faults, fc.seed if fc.seed is not None else seed


def check_endpoints(ff: FaultFile, on: dict[str, bool], source: str) -> None:
    """Refuse faults of endpoints the configuration switches off.

    :raises ConfigError: naming the fault's endpoint field.
    """
    for i, f in enumerate(ff.fault):
        if not on.get(f.endpoint, False):
            raise ConfigError(
                source, f"fault.{i}.endpoint", f"{f.endpoint} is switched off in the configuration"
            )
