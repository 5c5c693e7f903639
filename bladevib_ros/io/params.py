"""Standard ROS 2 parameter files, read without rclpy.

``bladevib analyze`` takes the very parameter file the live graph uses, so the
offline path and the nodes run the core with the same settings. Keys follow
rcl's matching: ``/**`` applies to every node, ``/**/<name>`` and ``<name>``
(or ``/<name>``) to one node; more specific entries win.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from bladevib_ros.errors import InputError


class ParamsError(InputError):
    """A parameter file that is not a ROS 2 parameter YAML."""


def load_param_file(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ParamsError(f"parameter file not found: {path}")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict) or any(not isinstance(v, dict) or "ros__parameters" not in v for v in doc.values()):
        raise ParamsError(f"{path}: not a ROS 2 parameter file: every top-level key needs a 'ros__parameters:' mapping")
    return doc


def node_params(doc: dict, node_name: str) -> dict:
    """The parameters that rcl would give node ``node_name`` (no namespace) from ``doc``."""
    merged: dict = {}
    for key in ("/**", f"/**/{node_name}", node_name, f"/{node_name}"):
        merged.update(doc.get(key, {}).get("ros__parameters", {}) or {})
    return merged

