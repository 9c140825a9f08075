"""Load a TOML configuration, apply command-line overrides, validate once.

Errors become one :class:`~bench_server.core.errors.ConfigError` naming the source (the file
or the command-line option), the dotted field and the reason.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from bench_server.config.checks import physics_errors
from bench_server.config.schema import BenchConfig
from bench_server.core.errors import ConfigError

if TYPE_CHECKING:
    from collections.abc import Mapping

#: source name used when no file is given
DEFAULTS = "<built-in defaults>"


def _set(data: dict[str, Any], dotted: str, value: object) -> None:
    node = data
    *parents, leaf = dotted.split(".")
    for key in parents:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(DEFAULTS, dotted, f"{key} is not a table")
        node = child
    node[leaf] = value


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file; raise :class:`ConfigError` naming it when that fails."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(str(path), "", f"cannot read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(str(path), "", f"not UTF-8 text: {err.reason}") from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), "", f"invalid TOML: {err}") from err


def _describe(err: Mapping[str, Any]) -> str:
    msg = str(err["msg"])
    if err.get("type") not in ("missing", "extra_forbidden") and "input" in err:
        inp = err["input"]
        if not isinstance(inp, dict):
            msg += f" (got {inp!r})"
    return msg


def validation_error(err: ValidationError) -> tuple[str, str]:
    """Return ``(dotted field, reason)`` of the first error of a pydantic ``err``."""
    first = err.errors()[0]
    field = ".".join(str(p) for p in first["loc"])
    return field or "<top level>", _describe(first)


def source_of(
    field: str, path: str | Path | None, overrides: Mapping[str, tuple[object, str]]
) -> str:
    """Where the value of ``field`` came from: a command-line option, the file, or the defaults.

    A field counts as the option's when the option set it or a field inside it.
    """
    for dotted, (_value, option) in overrides.items():
        if field == dotted or field.startswith(dotted + "."):
            return f"option {option}"
    if path is None:
        return DEFAULTS
    try:
        node: Any = read_toml(Path(path))
    except ConfigError:
        return str(path)
    for key in field.split("."):
        if not isinstance(node, dict) or key not in node:
            return f"{path} (default)"
        node = node[key]
    return str(path)


def load_config(
    path: str | Path | None = None,
    overrides: Mapping[str, tuple[object, str]] | None = None,
) -> BenchConfig:
    """Read, override and validate a configuration.

    :param path: TOML file; ``None`` uses the built-in defaults.
    :param overrides: ``{dotted field: (value, option name)}`` from the command line.
    :raises ConfigError: on the first problem, naming source, field and reason.
    :return: the validated, frozen configuration.
    """
    source = DEFAULTS if path is None else str(path)
    data: dict[str, Any] = {} if path is None else read_toml(Path(path))
    overrides = dict(overrides or {})
    for dotted, (value, _option) in overrides.items():
        _set(data, dotted, value)

    def _source_of(field: str) -> str:
        if field in overrides:
            return f"option {overrides[field][1]}"
        return source

    try:
        cfg = BenchConfig.model_validate(data)
    except ValidationError as err:
        field, reason = validation_error(err)
        raise ConfigError(_source_of(field), field, reason) from err
    problems = physics_errors(cfg)
    if problems:
        field, reason = problems[0]
        raise ConfigError(_source_of(field), field, reason)
    return cfg
