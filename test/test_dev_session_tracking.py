"""The tracker on the independent renderer's hard-mounted session, against the image positions its truth implies."""
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from bladevib_ros.core.tracker import MultiPointTracker
from bladevib_ros.io.bag import SessionBag
from bladevib_ros.io.points import load_points
from bladevib_ros.io.rectified import bag_frames

HARDMOUNT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dev_sessions" / "dev_hardmount_ambient"
FRAMES = 400  # the camera rolls by up to 0.71 deg within them


def true_positions(session: Path, n: int) -> dict[str, np.ndarray]:
    """(n, 2) rectified image position of every point per frame: the structure plane at the scene's distance, blade
    points displaced along x by ground_truth.csv, seen from camera_truth.csv's poses (camera of frame 0 = world)."""
    scene = yaml.safe_load((session / "scene.yaml").read_text())
    k = np.array(scene["truth"]["camera"]["P"])[:, :3]
    cam = np.genfromtxt(session / "camera_truth.csv", delimiter=",", names=True)[:n]
    gt = np.genfromtxt(session / "ground_truth.csv", delimiter=",", names=True)[:n]
    rot = Rotation.from_rotvec(np.radians(np.column_stack([cam["rot_x_deg"], cam["rot_y_deg"], cam["rot_z_deg"]])))
    centre = np.column_stack([cam["cam_x_m"], cam["cam_y_m"], cam["cam_z_m"]])
    out = {}
    for p in scene["truth"]["points"]:
        world = np.tile(scene["turbine"]["distance_m"] * np.linalg.solve(k, [p["x"], p["y"], 1.0]), (n, 1))
        if p["role"] == "blade":
            world[:, 0] += gt[f"{p['id']}_dx_mm"] / 1000.0
        uvw = rot.inv().apply(world - centre) @ k.T
        out[p["id"]] = uvw[:, :2] / uvw[:, 2:]
    return out


@pytest.mark.slow
@pytest.mark.skipif(not HARDMOUNT.is_dir(), reason="../shared/data/dev_sessions not beside the repo")
def test_hard_mounted_session_fixed_points_and_blade_edges():
    points = load_points(HARDMOUNT / "points.yaml")
    tracker = MultiPointTracker(points)
    with SessionBag(HARDMOUNT) as session:
        frames = [tracker.update(grey, stamp) for _, (stamp, grey) in zip(range(FRAMES), bag_frames(session))]
    truth = true_positions(HARDMOUNT, len(frames))
    for i, pid in enumerate(points.ids):
        e = np.column_stack([[f.x[i] for f in frames], [f.y[i] for f in frames]]) - truth[pid]
        e -= e[0]
        assert all(f.valid[i] for f in frames), pid
        n = tracker.edge_normal[i]
        if pid.startswith("F"):  # roll-free: 0.07 / 0.06 px RMS with a translation-scale fit
            assert np.sqrt(np.mean(e ** 2)) < 0.03, pid
        else:  # across the edge, in px along x (the blade bends along x); P3/P4 0.08 / 0.07 px with the edge model
            assert np.isfinite(n).all()
            assert np.sqrt(np.mean(((e @ n) / n[0]) ** 2)) < 0.05, pid
