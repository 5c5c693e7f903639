"""Settings a node exposes as ROS parameters and ``bladevib analyze`` reads from the same file.

A core module lists its settings once (name, default, description, range);
the node declares exactly these as parameters and the offline path fills the
same names from the graph's parameter YAML, so both build the core with
identical values.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from bladevib_ros.errors import InputError


@dataclass(frozen=True)
class Setting:
    name: str
    default: object
    description: str
    min_value: float | None = None
    max_value: float | None = None


class SettingsError(InputError):
    """A parameter value of the wrong type or out of its range."""


def resolve(schema: Sequence[Setting], values: Mapping) -> dict:
    """Defaults overlaid with ``values`` (unknown names ignored), checked against type and range."""
    out = {}
    for s in schema:
        value = values.get(s.name, s.default)
        if isinstance(s.default, bool):
            ok = isinstance(value, bool)
        elif isinstance(s.default, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and isinstance(s.default, float):
                value = float(value)
            elif ok and not float(value).is_integer():
                ok = False
        elif isinstance(s.default, (list, tuple)):
            ok = isinstance(value, (list, tuple))
            value = list(value) if ok else value
        else:
            ok = isinstance(value, type(s.default))
        if not ok:
            raise SettingsError(f"parameter {s.name}: expected {type(s.default).__name__}, got {value!r}")
        if s.min_value is not None and not (s.min_value <= value <= s.max_value):
            raise SettingsError(f"parameter {s.name}: {value} outside [{s.min_value}, {s.max_value}]")
        out[s.name] = value
    return out
