"""A change of the monitoring points at run time: where tracking resumes.

The console sends the whole new set with the points' configured (first-frame)
positions; where the change applies the scene has moved (drift, vibration), so
the points that were there already carry on from where the tracker has them
(:func:`continue_from`) and only the new ones start where they were clicked.
Live and in a replay the tracker has them at the same place, so both restart alike.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from bladevib_ros.core.types import PointsConfig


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


def forget_moved(old: PointsConfig, pos_px: np.ndarray, moved) -> np.ndarray:
    """``pos_px`` with the rows of the points in ``moved`` (ids) unknown (NaN): a moved point restarts where it was put."""
    out = np.array(pos_px, dtype=float)
    out[[i for i, pid in enumerate(old.ids) if pid in moved]] = np.nan
    return out
