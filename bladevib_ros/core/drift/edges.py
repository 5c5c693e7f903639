"""Edge points: a blade displacement from its across-edge part alone; the track frame's normals checked."""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.drift.params import DriftError


def across_edges(d_px: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Blade displacements [n, 2] with each edge point's rebuilt from its across-edge part n.d alone.

    The tracker measures an edge point across its edge only. Along the edge its position is the
    fixed points' image similarity applied to the first frame (``core/tracker.py``), which has
    neither the parallax nor the keystone that this stage models. That error (a few per cent of
    the drift) would reach the measure axis through the edge's lean from it (a few degrees), so
    only a = n.d is kept. The blade vibrates along an image axis (``measure_axis``, interfaces.md),
    here the axis e nearer the normal (the one ``AnalysisResult.axis_status`` reports): d = a / (n.e) e.
    Not (n.d) n: on an edge leaning by l from e that reads the motion along e times cos² l (1.1 %
    low at 6 deg), since a tapered blade's edges are not parallel to the axis it bends across. Along
    the other axis the result is 0, the model's, not a measurement. ``normal``: unit normals [n, 2]
    in the reference frame's image, NaN rows for points measured in 2-D (returned as they are).
    """
    edge = np.isfinite(normal).all(axis=1)
    if not edge.any():
        return d_px
    out = d_px.copy()
    n = normal[edge]
    rows = np.arange(len(n))
    axis = (np.abs(n[:, 1]) > np.abs(n[:, 0])).astype(int)  # the image axis nearer the normal
    along = np.zeros_like(n)
    along[rows, axis] = np.einsum("ij,ij->i", n, d_px[edge]) / n[rows, axis]
    out[edge] = along
    return out


def checked_edge_normals(normal, n_points: int) -> np.ndarray | None:
    """``TrackFrame.edge_normal`` checked: [n_points, 2], each row a unit vector or NaN (None passes)."""
    if normal is None:
        return None
    a = np.asarray(normal, float)
    if a.shape != (n_points, 2):
        raise DriftError(f"track frame's edge normals have shape {a.shape}, expected ({n_points}, 2)")
    given = ~np.isnan(a).all(axis=1)
    if not np.all(np.abs(np.hypot(a[given, 0], a[given, 1]) - 1.0) < 1e-3):  # inf or a half-NaN row fails too
        raise DriftError("track frame has an edge normal that is not a unit vector (or NaN for a 2-D point)")
    return a


# ---------------------------------------------------------------- the compensator
