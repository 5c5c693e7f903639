"""The image positions implied by an independent-renderer session's truth, and the tracker scored against them.

``bladevib analyze`` scores displacements, which mix the tracker's error with the drift compensation's. The
sessions' ``camera_truth.csv`` (pose per frame) and ``ground_truth.csv`` (blade displacement) give where every
point lies in each rectified frame, so the tracker alone can be scored: fixed points in 2-D, blade edges across
the edge (their along-edge coordinate is a prediction, :mod:`bladevib_ros.core.tracker`), in px along the
measure axis x.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from bladevib_ros.core.similarity import fit_similarity


def true_positions(session: Path, n: int | None = None) -> dict[str, np.ndarray]:
    """(n, 2) rectified image position of every point per frame: the structure plane at the scene's distance, blade
    points displaced along x by ground_truth.csv, seen from camera_truth.csv's poses (camera of frame 0 = world,
    camera-to-world rotation vectors)."""
    scene = yaml.safe_load((session / "scene.yaml").read_text())
    k = np.array(scene["truth"]["camera"]["P"])[:, :3]
    cam = np.genfromtxt(session / "camera_truth.csv", delimiter=",", names=True)[:n]
    gt = np.genfromtxt(session / "ground_truth.csv", delimiter=",", names=True)[:n]
    rot = Rotation.from_rotvec(np.radians(np.column_stack([cam["rot_x_deg"], cam["rot_y_deg"], cam["rot_z_deg"]])))
    centre = np.column_stack([cam["cam_x_m"], cam["cam_y_m"], cam["cam_z_m"]])
    out = {}
    for p in scene["truth"]["points"]:
        world = np.tile(scene["turbine"]["distance_m"] * np.linalg.solve(k, [p["x"], p["y"], 1.0]), (len(cam), 1))
        if p["role"] == "blade":
            world[:, 0] += gt[f"{p['id']}_dx_mm"] / 1000.0
        uvw = rot.inv().apply(world - centre) @ k.T
        out[p["id"]] = uvw[:, :2] / uvw[:, 2:]
    return out


def tracking_errors(session: Path, frames: list, ids: list[str], edge_normal: np.ndarray) -> dict[str, np.ndarray]:
    """Per point, the tracker's error relative to its first frame in the valid frames: (m, 2) px for a 2-D point,
    (m,) px along x for an edge (across the edge divided by the normal's x component)."""
    truth = true_positions(session, len(frames))
    out = {}
    for i, pid in enumerate(ids):
        e = np.column_stack([[f.x[i] for f in frames], [f.y[i] for f in frames]]) - truth[pid]
        e = (e - e[0])[np.array([f.valid[i] for f in frames])]
        n = edge_normal[i]
        out[pid] = (e @ n) / n[0] if np.isfinite(n).all() else e
    return out


def blade_signal_px(session: Path, ids: list[str], n: int | None = None) -> dict[str, np.ndarray]:
    """Per blade point of ``ids``, its true displacement along x per frame in px at the blade (ground_truth.csv's
    mm over the truth's ``mm_per_px_at_blade_t0``): the signal the tracker's error is set against."""
    mm_per_px = yaml.safe_load((session / "scene.yaml").read_text())["truth"]["mm_per_px_at_blade_t0"]
    gt = np.genfromtxt(session / "ground_truth.csv", delimiter=",", names=True)[:n]
    return {pid: gt[f"{pid}_dx_mm"] / mm_per_px for pid in ids if f"{pid}_dx_mm" in gt.dtype.names}


def fixed_point_transfer(session: Path, frames: list, ids: list[str], fixed: list[str], edge_normal: np.ndarray
                         ) -> dict[str, np.ndarray]:
    """Per blade point, the part of a fixed-point drift compensation's error that the fixed points' tracking error
    alone makes (px along x; across the edge for an edge point, as :func:`tracking_errors`): the similarity that maps
    the fixed points' first-frame positions onto their tracked ones minus the one onto their true ones, both applied
    to the point's first-frame position, in every frame where every fixed point is valid."""
    truth = true_positions(session, len(frames))
    k = [ids.index(f) for f in fixed]
    tracked = np.stack([np.column_stack([[f.x[i] for f in frames], [f.y[i] for f in frames]]) for i in k], axis=1)
    true_f = np.stack([truth[f] for f in fixed], axis=1)
    ok = np.array([all(f.valid[i] for i in k) for f in frames])
    out = {}
    for i, pid in enumerate(ids):
        if pid in fixed:
            continue
        p0 = truth[pid][:1]
        d = np.array([fit_similarity(tracked[0], tracked[t]).transform.apply(p0)[0]
                      - fit_similarity(true_f[0], true_f[t]).transform.apply(p0)[0] for t in np.flatnonzero(ok)])
        n = edge_normal[i]
        out[pid] = (d @ n) / n[0] if np.isfinite(n).all() else d[:, 0]
    return out
