"""What the drift estimators share: the camera's intrinsics, the reference frame, a frame's pose and output."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bladevib_ros.core.drift.rotations import swing


@dataclass(frozen=True)
class Intrinsics:
    """The rectified camera matrix K (tracks are in rectified pixels), its inverse, mean focal length, principal point."""

    K: np.ndarray
    K_inv: np.ndarray
    f_px: float
    pp: np.ndarray

    @classmethod
    def of(cls, camera) -> Intrinsics:
        """From a ``core.camera.CameraModel`` (or anything with a 3x4 ``P``)."""
        P = np.asarray(camera.P, float).reshape(3, 4)
        K = P[:, :3].copy()
        return cls(K, np.linalg.inv(K), float(0.5 * (K[0, 0] + K[1, 1])), K[:2, 2].copy())

    def derotate(self, pts: np.ndarray, R: np.ndarray | None) -> np.ndarray:
        """Image points [n, 2] through the homography K R K^-1 (as they are with R None)."""
        if R is None:
            return pts
        H = self.K @ R @ self.K_inv
        h = np.column_stack([pts, np.ones(len(pts))]) @ H.T
        return h[:, :2] / h[:, 2:3]


@dataclass
class Pose:
    """A frame's camera pose from telemetry, relative to the reference frame's."""

    rot_ref_from_i: np.ndarray | None  # R_rel^T: camera i -> reference camera orientation
    tau_m: np.ndarray | None  # camera displacement in reference camera axes (c_ref - c_i)
    range_m: float | None
    _swing: np.ndarray | None = field(default=None, repr=False)

    @property
    def swing(self) -> np.ndarray:
        """:func:`swing` of ``rot_ref_from_i`` (computed once: de-rotation and twist both use it)."""
        if self._swing is None:
            self._swing = swing(self.rot_ref_from_i)
        return self._swing


@dataclass
class Reference:
    """The first frame: every later one is measured against it."""

    stamp_ns: int
    pts: np.ndarray  # [n, 2] reference positions of every point
    pivot: np.ndarray  # the fixed points' centroid (the blade points' without fixed points): similarities are about it
    lever_px: float  # px per unit of log s / theta
    R_cam: np.ndarray | None = None
    query_ns: int | None = None  # the telemetry instant R_cam is of
    # R_cam^T R_cam' as rotation vectors, from and to, R_cam' estimated again with the chosen smoothing, and
    # the stamp from which the change is blended in
    refined: tuple[np.ndarray, np.ndarray, int] | None = None
    c_m: np.ndarray | None = None
    range_m: float | None = None


@dataclass
class Measured:
    """What a mode measured in one frame (:mod:`~.modes`)."""

    x: np.ndarray | None = None  # the fixed points' plane similarity (log s, theta, tx, ty); None: d_px is final
    ratio: float | None = None  # carried to the blade's plane with this depth ratio (None: not carried)
    q: np.ndarray | None = None  # every point, de-rotated
    d_px: np.ndarray | None = None
    scale: float = float("nan")
    steps: list = field(default_factory=list)  # scale's and rotation's rts._Step (or None); empty without those filters


@dataclass
class Unfinished:
    """A frame measured but not yet output (``smoothing_lag_frames``): what ``DriftCompensator._finish``
    needs to turn its similarity into displacements."""

    stamp_ns: int
    x: np.ndarray | None  # the fixed points' plane similarity (log s, theta, tx, ty); None: d_px is final
    ratio: float | None  # carried to the blade's plane with this depth ratio (None: not carried)
    q_blade: np.ndarray | None  # the blade points, de-rotated
    d_px: np.ndarray | None
    scale: float
    steps: list  # scale's and rotation's _Step (or None), empty in the modes without those filters
    blade: np.ndarray  # the blade points as tracked
    blade_ok: np.ndarray
    normals: np.ndarray | None  # the blade points' edge normals
    mm_per_px_ref: float
    flags: dict
