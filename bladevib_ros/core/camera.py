"""Pinhole camera with lens distortion, and rectification of images and points.

The model of ``sensor_msgs/CameraInfo`` and OpenCV [1]_: ``plumb_bob`` (Brown-Conrady [2]_,
``D = (k1, k2, p1, p2, k3)``) and ``rational_polynomial`` (``D`` with k4..k6), formula in
:meth:`CameraModel.distort_normalized`. The rectified image is an ideal pinhole camera
rotated by ``R`` with matrix ``P[:, :3]``, as image_proc defines it. Pixels (px) have
their origin at the centre of the top-left pixel (OpenCV, ROS, points.yaml).

.. [1] OpenCV, calib3d module, ``initUndistortRectifyMap`` / ``projectPoints``.
.. [2] D. C. Brown, "Decentering distortion of lenses", Photogrammetric Engineering 32(3), 444-462, 1966.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from bladevib_ros.errors import InputError

#: number of coefficients of each supported CameraInfo distortion model
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}


class CameraModelError(InputError):
    """A calibration that cannot be used (missing, inconsistent or unsupported)."""


class ImageSizeError(InputError):
    """An image whose size is not the calibrated one."""


def _matrix(values, shape: tuple[int, int], name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size != shape[0] * shape[1]:
        raise CameraModelError(f"{name} needs {shape[0] * shape[1]} values, got {arr.size}")
    arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise CameraModelError(f"{name} has non-finite values")
    return arr


@dataclass(eq=False)
class CameraModel:
    """Intrinsic calibration of one camera, as in sensor_msgs/CameraInfo.

    ``P`` defaults to ``[K | 0]`` and ``R`` to the identity (a monocular camera
    rectified to its own camera matrix). Missing trailing distortion
    coefficients are zero (a 4-coefficient plumb_bob is valid).
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    P: np.ndarray | None = None
    name: str = "camera"

    def __post_init__(self) -> None:
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"image size {self.width}x{self.height} is not positive")
        if self.distortion_model not in DISTORTION_MODELS:
            raise CameraModelError(f"unsupported distortion model {self.distortion_model!r} "
                                   f"(want {' or '.join(DISTORTION_MODELS)})")
        self.K = _matrix(self.K, (3, 3), "K")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0 or not np.allclose(self.K[2], [0, 0, 1]) or self.K[1, 0] != 0:
            raise CameraModelError("K is not a calibrated camera matrix (fx, fy > 0, last row 0 0 1)")
        if self.K[0, 1] != 0:
            # OpenCV's rectification maps ignore the skew term, so points and images would disagree.
            raise CameraModelError("K has a non-zero skew, which OpenCV's rectification does not model")
        n = DISTORTION_MODELS[self.distortion_model]
        d = np.asarray(self.D, dtype=np.float64).ravel()
        if d.size > n or not np.all(np.isfinite(d)):
            raise CameraModelError(f"{self.distortion_model} takes at most {n} finite coefficients, got {d.size}")
        self.D = np.concatenate([d, np.zeros(n - d.size)])
        self.R = _matrix(self.R, (3, 3), "R")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6):
            raise CameraModelError("R is not a rotation matrix")
        self.P = np.hstack([self.K, np.zeros((3, 1))]) if self.P is None else _matrix(self.P, (3, 4), "P")
        if self.P[0, 0] <= 0 or self.P[1, 1] <= 0 or self.P[0, 1] != 0:
            raise CameraModelError("P is not a projection matrix (fx', fy' > 0, no skew)")
        self.name = str(self.name)

    def __eq__(self, other) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return ((self.width, self.height, self.distortion_model) == (other.width, other.height, other.distortion_model)
                and all(np.array_equal(a, b) for a, b in ((self.K, other.K), (self.D, other.D),
                                                         (self.R, other.R), (self.P, other.P))))

    __hash__ = None  # mutable arrays

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), the order OpenCV wants."""
        return self.width, self.height

    @property
    def P33(self) -> np.ndarray:
        """The rectified camera matrix (the part of P that maps rays to pixels)."""
        return self.P[:, :3]

    # --- conversions -------------------------------------------------------
    @classmethod
    def from_camera_info(cls, msg) -> CameraModel:
        """From a sensor_msgs/CameraInfo (rclpy or rosbags message; ROS 1 capitals too)."""
        def get(name):
            return getattr(msg, name, None) if hasattr(msg, name) else getattr(msg, name.upper())

        k = np.asarray(get("k"), dtype=np.float64)
        if k.size != 9 or not np.any(k):
            raise CameraModelError("camera_info has no camera matrix K (camera not calibrated)")
        r = np.asarray(get("r"), dtype=np.float64)
        p = np.asarray(get("p"), dtype=np.float64)
        header = getattr(msg, "header", None)
        return cls(width=int(msg.width), height=int(msg.height), K=k, D=np.asarray(get("d"), dtype=np.float64),
                   distortion_model=str(msg.distortion_model or "plumb_bob"),
                   R=r if r.size == 9 and np.any(r) else np.eye(3),
                   P=p if p.size == 12 and np.any(p) else None,
                   name=(header.frame_id if header is not None and header.frame_id else "camera"))

    def to_camera_info_fields(self) -> dict:
        """Keyword arguments for sensor_msgs/CameraInfo (lists of floats)."""
        return {"width": self.width, "height": self.height, "distortion_model": self.distortion_model,
                "d": [float(v) for v in self.D], "k": [float(v) for v in self.K.ravel()],
                "r": [float(v) for v in self.R.ravel()], "p": [float(v) for v in self.P.ravel()]}

    def with_optimal_projection(self, alpha: float = 0.0) -> CameraModel:
        """A copy whose P keeps only valid pixels (alpha 0) or all raw pixels (alpha 1).

        As ROS's camera_calibration sets P: ``cv2.getOptimalNewCameraMatrix``.
        """
        new_k, _ = cv2.getOptimalNewCameraMatrix(self.K, self.D, self.size, float(alpha), self.size)
        return CameraModel(self.width, self.height, self.K, self.D, self.distortion_model, self.R,
                           np.hstack([new_k, np.zeros((3, 1))]), self.name)

    # --- the forward model -------------------------------------------------
    def distort_normalized(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted normalised coordinates of ideal ones, and the 2x2 Jacobian per point.

        ``xy`` is (N, 2); returns ``xy''`` (N, 2) and ``J`` (N, 2, 2) with
        ``J[i] = d xy''_i / d xy_i`` (the formula below, differentiated).

        For a ray with normalised coordinates ``(x, y)`` (x right, y down, z forward)::

            r² = x² + y²,   g = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
            x'' = x g + 2 p1 x y + p2 (r² + 2x²),   y'' = y g + p1 (r² + 2y²) + 2 p2 x y

        and the raw pixel is ``u = fx x'' + cx``, ``v = fy y'' + cy``.
        """
        k1, k2, p1, p2, k3, k4, k5, k6 = np.concatenate([self.D, np.zeros(8 - self.D.size)])
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        g = a / b
        da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
        dg = (da * b - a * db) / (b * b)  # dg/d(r^2)
        xd = x * g + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * g + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        jac = np.empty((xy.shape[0], 2, 2))
        jac[:, 0, 0] = g + 2 * x * x * dg + 2 * p1 * y + 6 * p2 * x
        jac[:, 0, 1] = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
        jac[:, 1, 0] = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
        jac[:, 1, 1] = g + 2 * y * y * dg + 6 * p1 * y + 2 * p2 * x
        return np.column_stack([xd, yd]), jac


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must be an (N, 2) array, got shape {pts.shape}")
    return pts


def _apply(matrix: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Homogeneous transform of (N, 2) points by a 3x3 matrix."""
    h = np.column_stack([pts, np.ones(len(pts))]) @ matrix.T
    return h[:, :2] / h[:, 2:3]


class Rectifier:
    """Rectification of images and points for one calibration (image_proc's rectify).

    The remap tables are built once, here; ``rectify`` only samples. They are
    exact float tables by default. ``fixed_point=True`` gives OpenCV's 16-bit
    integer tables (``CV_16SC2`` plus a 1/32-px interpolation table), which
    round the sampling position to 1/32 px (at most 1/64 px off); they are
    opt-in, as they are not faster than OpenCV's vectorised float remap
    (docs/bench/undistort.md).
    ``roi = (x, y, w, h)`` in rectified pixels restricts the output to that
    window (only those pixels are computed); 0 for w or h means full size.
    Point functions always use full rectified coordinates.

    A rectified pixel ``(u', v')`` looks along ``R^-1 P33^-1 (u', v', 1)`` in the raw camera frame.
    """

    def __init__(self, model: CameraModel, interpolation: int = cv2.INTER_LINEAR, *,
                 fixed_point: bool = False, roi: tuple[int, int, int, int] | None = None):
        self.model = model
        self.interpolation = int(interpolation)
        self.fixed_point = bool(fixed_point)
        self.roi = self._check_roi(roi)
        x, y, w, h = self.roi
        map_type = cv2.CV_16SC2 if self.fixed_point else cv2.CV_32FC1
        map1, map2 = cv2.initUndistortRectifyMap(model.K, model.D, model.R, model.P33, model.size, map_type)
        # Slicing the full maps keeps the ROI output identical to a crop of the full output.
        self._map1 = np.ascontiguousarray(map1[y:y + h, x:x + w])
        self._map2 = np.ascontiguousarray(map2[y:y + h, x:x + w])

    def _check_roi(self, roi) -> tuple[int, int, int, int]:
        width, height = self.model.size
        if roi is None:
            return 0, 0, width, height
        x, y, w, h = (int(v) for v in roi)
        w = width - x if w == 0 else w
        h = height - y if h == 0 else h
        if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > width or y + h > height:
            raise CameraModelError(f"roi {tuple(roi)} is not inside the {width}x{height} image")
        return x, y, w, h

    def rectify(self, img: np.ndarray) -> np.ndarray:
        """The rectified image (mapped to P; pixels seeing outside the raw image are 0)."""
        if img.shape[:2] != (self.model.height, self.model.width):
            raise ImageSizeError(f"image is {img.shape[1]}x{img.shape[0]}, calibration is "
                                 f"{self.model.width}x{self.model.height}")
        return cv2.remap(img, self._map1, self._map2, self.interpolation, borderMode=cv2.BORDER_CONSTANT)

    def distort_points(self, rect_points) -> np.ndarray:
        """Raw pixel positions (N, 2) of rectified ones: the exact forward model, as the maps use it."""
        pts = _as_points(rect_points)
        m = self.model
        rays = np.column_stack([pts, np.ones(len(pts))]) @ np.linalg.inv(m.P33 @ m.R).T
        xy = rays[:, :2] / rays[:, 2:3]
        xy_d, _ = m.distort_normalized(xy)
        return _apply(m.K, xy_d)

    def undistort_points(self, raw_points, *, tol_px: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Rectified pixel positions (N, 2) of raw ones (inverse of :meth:`distort_points`).

        Newton's method on the forward model, started from OpenCV's
        fixed-point iteration; points where it does not converge to ``tol_px``
        (outside the lens model's invertible region) come back as NaN.
        """
        pts = _as_points(raw_points)
        m = self.model
        if len(pts) == 0:
            return pts.copy()
        target = _apply(np.linalg.inv(m.K), pts)
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 20, 1e-9)
        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), m.K, m.D, criteria=criteria).reshape(-1, 2)
        tol = tol_px / max(m.K[0, 0], m.K[1, 1])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for _ in range(max_iter):
                xy_d, jac = m.distort_normalized(xy)
                res = target - xy_d
                # 2x2 solve written out: a singular Jacobian (beyond the lens model's fold)
                # gives inf/NaN for that point only instead of failing the whole batch.
                det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
                delta = np.column_stack([jac[:, 1, 1] * res[:, 0] - jac[:, 0, 1] * res[:, 1],
                                         jac[:, 0, 0] * res[:, 1] - jac[:, 1, 0] * res[:, 0]]) / det[:, None]
                xy = xy + delta
                if not np.any(np.hypot(delta[:, 0], delta[:, 1]) >= tol):  # NaN steps count as done
                    break
            residual = np.hypot(*(m.distort_normalized(xy)[0] - target).T)
            rect = _apply(m.P33 @ m.R, xy)
        rect[~(residual < 10 * tol)] = np.nan  # also catches NaN
        return rect
