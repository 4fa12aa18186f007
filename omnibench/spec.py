"""Declared spec fields: defaults, units, docs and validation for TOML tables.

A rig (or any configurable thing) declares its fields once as a nested dict
of :class:`Field` (sub-tables are nested dicts). :func:`fill_spec` checks a
user's table against them: unknown keys and wrong types raise
:class:`~omnibench.errors.ConfigError` naming the field and the valid keys;
missing keys get their documented default. The filled table is what
``dataset.json`` records, so a dataset always says every value it used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .errors import ConfigError


@dataclass(frozen=True)
class Field:
    """A declared field: default, doc, unit, allowed values; ``minimum``: the smallest allowed number
    (``exclusive``: the value must be above it)."""

    default: Any
    doc: str
    unit: str = ""
    choices: tuple | None = None
    minimum: float | None = None
    exclusive: bool = False


def _check_range(path: str, value: Any, f: Field, where: str) -> None:
    if f.minimum is None or not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    if value < f.minimum or (f.exclusive and value == f.minimum):
        at = f"{where}: " if where else ""
        need = f"above {f.minimum:g}" if f.exclusive else f"at least {f.minimum:g}"
        raise ConfigError(f"{at}field {path!r} = {value!r} must be {need}" + (f" {f.unit}" if f.unit else ""), path)


def _check_type(path: str, value: Any, default: Any, where: str) -> Any:
    at = f"{where}: " if where else ""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{at}field {path!r} must be true or false, got {value!r}", path)
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{at}field {path!r} must be an integer, got {value!r}", path)
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{at}field {path!r} must be a number, got {value!r}", path)
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{at}field {path!r} must be a string, got {value!r}", path)
        return value
    if isinstance(default, (list, tuple)) and not default:  # a free-length list
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{at}field {path!r} must be a list, got {value!r}", path)
        return list(value)
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise ConfigError(f"{at}field {path!r} must be a list of {len(default)} numbers, got {value!r}", path)
        try:
            return [float(x) for x in value]
        except (TypeError, ValueError):
            raise ConfigError(f"{at}field {path!r} must be a list of numbers, got {value!r}", path) from None
    return value


def fill_spec(fields: dict, table: dict, where: str = "", prefix: str = "") -> dict:
    """Validate ``table`` against ``fields`` and fill defaults (recursively)."""
    at = f"{where}: " if where else ""
    if not isinstance(table, dict):
        raise ConfigError(f"{at}{prefix or 'table'} must be a table, got {table!r}", prefix.rstrip(".") or None)
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"{at}unknown field {prefix + unknown[0]!r}; valid: {', '.join(sorted(fields))}",
            prefix + unknown[0],
        )
    out = {}
    for key, f in fields.items():
        path = prefix + key
        if isinstance(f, dict):
            out[key] = fill_spec(f, table.get(key, {}), where, path + ".")
            continue
        value = _check_type(path, table[key], f.default, where) if key in table else f.default
        if isinstance(value, tuple):
            value = list(value)
        _check_range(path, value, f, where)
        if f.choices is not None and value not in f.choices:
            raise ConfigError(
                f"{at}field {path!r} = {value!r} is not one of: {', '.join(map(str, f.choices))}",
                path,
            )
        out[key] = value
    return out


def describe_fields(fields: dict, prefix: str = "") -> list[str]:
    """One line per field: ``name = default  # doc [unit]`` (for docs and --help)."""
    lines = []
    for key, f in fields.items():
        if isinstance(f, dict):
            lines += describe_fields(f, prefix + key + ".")
        else:
            unit = f" [{f.unit}]" if f.unit else ""
            lines.append(f"{prefix}{key} = {f.default!r}  # {f.doc}{unit}")
    return lines
