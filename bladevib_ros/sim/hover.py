"""Hover sessions as tracks with known truth, without rendering.

:func:`make_session`: known 3-D blade and fixed points projected through a
pinhole camera that moves with a known 6-DoF hover drift (position wander,
range change, attitude wander, optionally a hard-mounted camera's 0.5-2 Hz
attitude jitter), plus tracker noise; matching telemetry samples carry noise,
a constant attitude bias and latency. The camera pose is built with scipy's
Rotation and the body FLU -> optical convention, independently of
``core.drift``. :func:`sim_session` reads a rendered simulator session the
same way (its true tracks plus tracker noise).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bladevib_ros.core.types import PointsConfig, PointSpec, TelemetrySample, TrackFrame

# optical axes expressed in body FLU: x_opt = -y_body, y_opt = -z_body, z_opt = x_body (columns)
OPTICAL_IN_BODY = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Condition:
    """One synthetic hover session (SI units, degrees for angles)."""

    name: str
    duration_s: float = 20.0
    fps: float = 60.0
    f_px: float = 1400.0
    width: int = 1280
    height: int = 720
    range_m: float = 2.5  # blade depth
    depth_ratio: float = 1.0  # fixed-point depth / blade depth
    reference_length_mm: float = 400.0
    drift_m: float = 0.23  # lateral hover wander amplitude (0.23 m ~ 130 px at 2.5 m, f 1400)
    range_drift: float = 0.04  # relative range change amplitude
    attitude_wander_deg: float = 1.0
    jitter_deg: float = 0.0  # 0.5-2 Hz attitude jitter amplitude (hard-mounted camera)
    mount_pitch_deg: float = 0.0  # camera pitched down in the body by this (the rangefinder stays along body x)
    tracker_noise_px: float = 0.02
    att_noise_deg: float = 0.01
    att_bias_deg: float = 0.5
    pos_noise_m: float = 0.0005  # EKF output: little sample-to-sample noise ...
    pos_walk_m_per_sqrt_s: float = 0.002  # ... but it wanders
    range_noise_m: float = 0.002
    latency_s: float = 0.04  # telemetry stamps late by this
    att_rate_hz: float = 50.0
    pos_rate_hz: float = 30.0
    range_rate_hz: float = 20.0
    fixed_lost: tuple[float, float] | None = None  # (start_s, end_s) with no fixed points
    vib_mm: tuple[float, ...] = (4.0, 1.0, 0.5)
    vib_hz: tuple[float, ...] = (2.53, 6.41, 11.36)
    seed: int = 1


@dataclass
class Session:
    condition: Condition
    points: PointsConfig
    camera: object  # has .P
    frames: list[TrackFrame]
    telemetry: list[TelemetrySample]
    truth_mm: np.ndarray  # [n_frames, n_blade, 2]


@dataclass(frozen=True)
class _Cam:
    P: np.ndarray


class _Wander:
    """Sum of sines in [f_lo, f_hi] Hz, 0 at t = 0, peak about ``amp``; any t (exact telemetry)."""

    def __init__(self, rng: np.random.Generator, amp: float, f_lo: float, f_hi: float, duration_s: float, n: int = 6):
        self.freqs = rng.uniform(f_lo, f_hi, n)
        self.phases = rng.uniform(0, 2 * np.pi, n)
        grid = np.arange(0, duration_s, 0.01)
        peak = np.max(np.abs(self._raw(grid))) if amp > 0 else 1.0
        self.gain = amp / peak if peak > 0 else 0.0

    def _raw(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        x = np.sum(np.sin(2 * np.pi * self.freqs[:, None] * t[None, :] + self.phases[:, None]), axis=0)
        return x - np.sum(np.sin(self.phases))

    def __call__(self, t):
        return self.gain * self._raw(t)


class _Motion:
    """Body rotation (ENU) and position of the hovering UAV as functions of time."""

    def __init__(self, c: "Condition", rng: np.random.Generator):
        d = c.duration_s
        self.lat = [_Wander(rng, c.drift_m, 0.03, 0.4, d), _Wander(rng, c.drift_m, 0.03, 0.4, d)]
        self.fwd = _Wander(rng, c.range_drift * c.range_m, 0.02, 0.2, d)  # along the view: range change
        self.ang = [_Wander(rng, c.attitude_wander_deg, 0.02, 0.4, d) for _ in range(3)]
        self.jit = [_Wander(rng, c.jitter_deg, 0.5, 2.0, d, n=8) for _ in range(3)]

    def position(self, t):
        return np.column_stack([self.fwd(t), self.lat[0](t), 10.0 + self.lat[1](t)])  # body looks along +x (east)

    def body(self, t) -> Rotation:
        ang = np.column_stack([a(t) + j(t) for a, j in zip(self.ang, self.jit)])
        return Rotation.from_euler("xyz", ang, degrees=True)  # roll, pitch, yaw about fixed ENU axes


def _optical_in_body(c: Condition) -> np.ndarray:
    return Rotation.from_euler("y", c.mount_pitch_deg, degrees=True).as_matrix() @ OPTICAL_IN_BODY


def make_session(c: Condition) -> Session:
    rng = np.random.default_rng(c.seed)
    n = int(round(c.duration_s * c.fps))
    t = np.arange(n) / c.fps
    motion = _Motion(c, rng)
    body, pos = motion.body(t), motion.position(t)
    K = np.array([[c.f_px, 0, c.width / 2 - 0.5], [0, c.f_px, c.height / 2 - 0.5], [0, 0, 1.0]])
    R_cam = body.as_matrix() @ _optical_in_body(c)  # optical -> ENU
    R0, c0 = R_cam[0], pos[0]

    def world(u, v, z):  # a point seen at pixel (u, v), depth z in the first camera
        ray = np.linalg.inv(K) @ np.array([u, v, 1.0])
        return c0 + R0 @ (ray * z)

    z_f = c.range_m * c.depth_ratio
    half_px = 0.5 * c.reference_length_mm / 1000 * c.f_px / z_f
    fixed_uv = [(260.0, 360.0 - half_px), (260.0, 360.0 + half_px)]
    blade_uv = [(800.0, 200.0), (860.0, 360.0), (920.0, 520.0)]
    specs = [PointSpec(f"P{i + 1}", "blade", u, v, 32, 32) for i, (u, v) in enumerate(blade_uv)]
    specs += [PointSpec(f"F{i + 1}", "fixed", u, v, 48, 48) for i, (u, v) in enumerate(fixed_uv)]
    points = PointsConfig(tuple(specs), "x", c.reference_length_mm)
    # blade vibration along the first camera's image x (in-plane), per point a mode-shape weight
    vib = np.sum([a * np.sin(2 * np.pi * f * t + k) for k, (a, f) in enumerate(zip(c.vib_mm, c.vib_hz))], axis=0)
    vib -= vib[0]  # displacement relative to the first frame
    weights = np.array([1.0, 0.7, 0.4])
    truth = np.zeros((n, 3, 2))
    truth[:, :, 0] = vib[:, None] * weights[None, :]
    truth[:, :, 1] = 0.3 * vib[:, None] * weights[None, ::-1]
    X_blade0 = np.array([world(u, v, c.range_m) for u, v in blade_uv])
    X_fixed = np.array([world(u, v, z_f) for u, v in fixed_uv])
    frames = []
    for i in range(n):
        Xb = X_blade0 + (truth[i] / 1000.0) @ R0[:, :2].T
        X = np.vstack([Xb, X_fixed])
        Xc = (X - pos[i]) @ R_cam[i]  # world -> camera i: R_cam^T (X - c)
        uv = (Xc @ K.T)[:, :2] / Xc[:, 2:3]
        uv += rng.normal(0, c.tracker_noise_px, uv.shape) * (i > 0)
        valid = np.ones(len(X), bool)
        if c.fixed_lost and c.fixed_lost[0] <= t[i] < c.fixed_lost[1]:
            valid[3:] = False
        frames.append(TrackFrame(int(round(t[i] * 1e9)), uv[:, 0], uv[:, 1], np.ones(len(X)), np.ones(len(X)), valid))
    telemetry = _telemetry(c, motion, rng)
    cam = _Cam(np.hstack([K, np.zeros((3, 1))]))
    return Session(c, points, cam, frames, telemetry, truth)


def _telemetry(c: Condition, motion: _Motion, rng) -> list[TelemetrySample]:
    """Autopilot samples at their own rates, stamped ``latency_s`` late, with noise and bias."""
    out = []
    bias = Rotation.from_euler("xyz", rng.normal(0, c.att_bias_deg, 3), degrees=True)
    lat_ns = int(c.latency_s * 1e9)

    def sample_times(rate):
        return np.arange(0, c.duration_s, 1 / rate)

    ts = sample_times(c.att_rate_hz)
    noise = Rotation.from_euler("xyz", rng.normal(0, c.att_noise_deg, (len(ts), 3)), degrees=True)
    quat = (noise * bias * motion.body(ts)).as_quat()
    out += [TelemetrySample(int(round(t * 1e9)) + lat_ns, orientation=tuple(q)) for t, q in zip(ts, quat)]
    ts = sample_times(c.pos_rate_hz)
    walk = np.cumsum(rng.normal(0, c.pos_walk_m_per_sqrt_s / np.sqrt(c.pos_rate_hz), (len(ts), 3)), axis=0)
    pos = motion.position(ts) + walk + rng.normal(0, c.pos_noise_m, (len(ts), 3))
    out += [TelemetrySample(int(round(t * 1e9)) + lat_ns, position_m=tuple(p)) for t, p in zip(ts, pos)]
    ts = sample_times(c.range_rate_hz)
    normal = (motion.body(0.0).as_matrix()[0] @ _optical_in_body(c))[:, 2]  # the blade plane faces the first camera
    axis = motion.body(ts).as_matrix()[:, :, 0]  # the rangefinder looks along body x
    dist = c.range_m - (motion.position(ts) - motion.position(0.0)) @ normal
    rng_m = dist / (axis @ normal) + rng.normal(0, c.range_noise_m, len(ts))
    out += [TelemetrySample(int(round(t * 1e9)) + lat_ns, range_m=float(r)) for t, r in zip(ts, rng_m)]
    out.sort(key=lambda s: s.stamp_ns)
    return out


CONDITIONS = (
    Condition("ideal", drift_m=0.0, range_drift=0.0, attitude_wander_deg=0.0),
    Condition("range drift", drift_m=0.23, range_drift=0.04),
    Condition("attitude jitter", jitter_deg=0.6),
    Condition("fixed points lost 5 s", fixed_lost=(8.0, 13.0)),
)


def _csv_rows(path: Path) -> tuple[list[str], list[int], np.ndarray]:
    """Header, stamps (ns, parsed from the decimal text to keep every digit) and values."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    stamps, values = [], []
    for line in lines[1:]:
        cells = line.split(",")
        sec, _, frac = cells[0].partition(".")
        stamps.append(int(sec) * 1_000_000_000 + int((frac + "000000000")[:9]))
        values.append([float(c) for c in cells[1:]])
    return header, stamps, np.array(values)


def sim_session(scene: str, duration_s: float, tracker_noise_px: float = 0.02, seed: int = 0) -> tuple[Session, dict]:
    """A simulator session (``bladevib_ros.sim.ensure_session``) as tracks with known truth.

    Tracks are the simulator's true rectified positions (``track_truth.csv``) plus white
    tracker noise, telemetry is its ``telemetry.tlog`` read as the pipeline reads it
    (``io.tlog.read_tlog_telemetry``), the truth its ``ground_truth.csv``.
    """
    import yaml

    from bladevib_ros.core.camera import CameraModel
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.tlog import read_tlog_telemetry
    from bladevib_ros.sim import ensure_session

    bag = ensure_session(scene, duration_s=duration_s)
    points = load_points(bag / "points.yaml")
    doc = yaml.safe_load((bag / "scene.yaml").read_text())
    truth_doc = doc.get("truth", doc)  # the truth at the top level (SIM_VERSION >= 5), under truth: before
    with SessionBag(bag) as b:
        camera = CameraModel.from_camera_info(b.camera_info())
    header, stamps, xy = _csv_rows(bag / "track_truth.csv")
    cols = [header.index(f"{p.id}_x") - 1 for p in points.points]
    rng = np.random.default_rng(seed)
    frames = []
    for k, stamp in enumerate(stamps):
        x = xy[k, cols] + rng.normal(0, tracker_noise_px, len(cols)) * (k > 0)
        y = xy[k, [c + 1 for c in cols]] + rng.normal(0, tracker_noise_px, len(cols)) * (k > 0)
        n = len(cols)
        frames.append(TrackFrame(stamp, x, y, np.ones(n), np.ones(n), np.ones(n, bool)))
    gheader, gstamps, gt = _csv_rows(bag / "ground_truth.csv")
    if gstamps != stamps:
        raise ValueError(f"{bag}: ground_truth.csv and track_truth.csv rows differ")
    blade = [p.id for p in points.points if not p.is_fixed]
    truth = np.stack([np.column_stack([gt[:, gheader.index(f"{b}_dx_mm") - 1], gt[:, gheader.index(f"{b}_dy_mm") - 1]])
                      for b in blade], axis=1)
    telemetry = read_tlog_telemetry(bag / "telemetry.tlog")
    return Session(None, points, camera, frames, telemetry, truth), truth_doc
