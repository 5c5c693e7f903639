"""A change of the monitoring points at run time: its text (points.yaml + ``from_stamp_ns``) and where tracking resumes.

The console sends the whole new set with the points' configured (first-frame)
positions; where the change applies the scene has moved (drift, vibration), so
the points that were there already carry on from where the tracker has them
(:func:`continue_from`) and only the new ones start where they were clicked.
Live and in a replay the tracker has them at the same place, so both restart alike.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import yaml

from bladevib_ros.core.types import PointsConfig
from bladevib_ros.errors import InputError
from bladevib_ros.io.points import dump_points, parse_points


def change_text(points: PointsConfig, from_stamp_ns: int) -> str:
    """The message text of a change: points.yaml plus ``from_stamp_ns``."""
    return dump_points(points) + f"from_stamp_ns: {int(from_stamp_ns)}\n"


def parse_change(text: str) -> tuple[PointsConfig, int]:
    """(points, from_stamp_ns) of a change message; InputError when it is not one."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"points change: not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("from_stamp_ns"), int) or isinstance(doc["from_stamp_ns"], bool):
        raise InputError("points change: an integer from_stamp_ns is needed")
    return parse_points(doc), doc["from_stamp_ns"]


def continue_from(old: PointsConfig, pos_px: np.ndarray, changed: PointsConfig) -> PointsConfig:
    """``changed`` with every point that is in ``old`` at its current position ``pos_px`` (n_old x 2, NaN = unknown)."""
    index = {pid: i for i, pid in enumerate(old.ids)}
    out = []
    for p in changed.points:
        i = index.get(p.id)
        if i is not None and np.all(np.isfinite(pos_px[i])):
            p = replace(p, x=float(pos_px[i, 0]), y=float(pos_px[i, 1]))
        out.append(p)
    return replace(changed, points=tuple(out))
