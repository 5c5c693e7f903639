"""Intrinsic camera calibration from checkerboard views (Zhang's method [1]_).

Inner corners to sub-pixel precision by ``cv2.cornerSubPix`` [2]_; closed-form K from
the plane-to-image homographies of ≥ 3 views, then K, D and the board poses refined by
Levenberg-Marquardt (``cv2.calibrateCamera``). Reported: RMS reprojection error (px),
overall and per view.

.. [1] Z. Zhang, "A flexible new technique for camera calibration", IEEE Trans. PAMI 22(11), 1330-1334, 2000.
.. [2] W. Forstner and E. Gulch, "A fast operator for detection and precise location of
   distinct points, corners and centres of circular features", ISPRS 1987.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from bladevib_ros.core.camera import CameraModel
from bladevib_ros.errors import InputError

MIN_VIEWS = 3  # Zhang's method needs three homographies for K without constraints


class CalibrationError(InputError):
    """Calibration cannot be done with the given views or board."""


@dataclass(frozen=True)
class Board:
    """A planar checkerboard: ``cols`` x ``rows`` inner corners, squares of ``square_mm``."""

    cols: int
    rows: int
    square_mm: float

    def __post_init__(self):
        if self.cols < 3 or self.rows < 3:  # OpenCV's detector needs more than 2 corners each way
            raise CalibrationError(f"board {self.cols}x{self.rows} needs at least 3x3 inner corners")
        if not self.square_mm > 0:
            raise CalibrationError(f"square size {self.square_mm} mm must be positive")

    @classmethod
    def parse(cls, text: str, square_mm: float) -> Board:
        """From "9x6" (inner corners, columns x rows)."""
        try:
            cols, rows = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise CalibrationError(f"board size must look like 9x6 (inner corners), got {text!r}") from None
        return cls(cols, rows, float(square_mm))

    @property
    def pattern_size(self) -> tuple[int, int]:
        return self.cols, self.rows

    def object_points(self) -> np.ndarray:
        """Corner positions on the board plane (N, 3) in mm, z = 0, in OpenCV's corner order."""
        grid = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2) * self.square_mm
        return np.column_stack([grid, np.zeros(len(grid))]).astype(np.float32)


DETECT_PIXELS = 640 * 480  # larger images are searched at about this size, as ROS's calibrator does


def find_board(mono8: np.ndarray, board: Board, *, fast_check: bool = True) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of ``board`` in a grey image, or None if it is not there.

    Images above VGA size are searched downscaled (the detector's cost grows
    with the pixel count, and frames without a board are the common case in a
    video); the corners are then refined on the full-resolution image. The
    sub-pixel window's half-width is a third of the smallest corner spacing
    (2 to 11 px): the refinement assumes straight edges through the corner,
    and over a wider window lens distortion bends them and the neighbouring
    squares' edges enter it.
    """
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    if fast_check:
        flags |= cv2.CALIB_CB_FAST_CHECK  # quick reject of frames without a board
    scale = max(1.0, float(np.sqrt(mono8.size / DETECT_PIXELS)))
    small = mono8 if scale == 1.0 else cv2.resize(mono8, None, fx=1 / scale, fy=1 / scale, interpolation=cv2.INTER_AREA)
    found, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=flags)
    if not found:
        return None
    if scale != 1.0:
        # pixel centres: x_full + 0.5 = (x_small + 0.5) * (full size / small size), per axis
        sx, sy = mono8.shape[1] / small.shape[1], mono8.shape[0] / small.shape[0]
        corners = ((corners + 0.5) * np.array([sx, sy], np.float32) - 0.5).astype(np.float32)
    pts = corners.reshape(board.rows, board.cols, 2)
    spacing = min(np.min(np.hypot(*np.diff(pts, axis=1).reshape(-1, 2).T)),
                  np.min(np.hypot(*np.diff(pts, axis=0).reshape(-1, 2).T)))
    half = int(np.clip(spacing / 3, 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    refined = cv2.cornerSubPix(mono8, corners, (half, half), (-1, -1), criteria)
    return refined.reshape(-1, 2).astype(np.float64)


@dataclass
class View:
    name: str
    corners: np.ndarray  # (N, 2) px


@dataclass
class CalibrationResult:
    model: CameraModel
    rms_px: float  # over all corners of all views
    per_view_rms_px: dict[str, float]
    std_intrinsics: dict[str, float]  # standard deviations: fx, fy, cx, cy, k1, ...
    views_used: int
    views_rejected: int  # frames in which no board was found
    rejected_names: list[str] = field(default_factory=list)

    def summary(self) -> str:
        m = self.model
        k = m.K
        lines = [f"views used: {self.views_used}, rejected (no board): {self.views_rejected}",
                 f"reprojection RMS: {self.rms_px:.4f} px",
                 f"fx {k[0, 0]:.3f} ± {self.std_intrinsics['fx']:.3f}, fy {k[1, 1]:.3f} ± {self.std_intrinsics['fy']:.3f}, "
                 f"cx {k[0, 2]:.3f} ± {self.std_intrinsics['cx']:.3f}, cy {k[1, 2]:.3f} ± {self.std_intrinsics['cy']:.3f}",
                 f"{m.distortion_model}: " + ", ".join(f"{v:.6g}" for v in m.D),
                 "per-view RMS (px):"]
        lines += [f"  {name}: {err:.4f}" for name, err in self.per_view_rms_px.items()]
        return "\n".join(lines)


_COEFF_NAMES = ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"]


def _flags(distortion_model: str, k_coefficients: int) -> int:
    """OpenCV flags for the radial terms to estimate (ROS's camera_calibration defaults to 2)."""
    if distortion_model == "plumb_bob":
        if k_coefficients not in (2, 3):
            raise CalibrationError("plumb_bob estimates 2 or 3 radial coefficients")
        return cv2.CALIB_FIX_K3 if k_coefficients == 2 else 0
    if distortion_model == "rational_polynomial":
        if k_coefficients not in (2, 3, 6):
            raise CalibrationError("rational_polynomial estimates 2, 3 or 6 radial coefficients")
        fixed = {2: cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6,
                 3: cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6, 6: 0}[k_coefficients]
        return cv2.CALIB_RATIONAL_MODEL | fixed
    raise CalibrationError(f"unsupported distortion model {distortion_model!r}")


def calibrate(views: list[View], image_size: tuple[int, int], board: Board, *,
              distortion_model: str = "plumb_bob", k_coefficients: int = 2, alpha: float = 0.0,
              name: str = "camera", rejected_names: list[str] | None = None) -> CalibrationResult:
    """Zhang calibration from views of ``board``; P from ``alpha`` as ROS's calibrator sets it.

    ``image_size`` is (width, height). ``alpha`` 0 keeps only valid pixels in the
    rectified image, 1 keeps every raw pixel.
    """
    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"found the {board.cols}x{board.rows} board in {len(views)} image(s); "
                               f"at least {MIN_VIEWS} are needed (10 or more for a good calibration)")
    obj = board.object_points()
    object_points = [obj] * len(views)
    image_points = [v.corners.astype(np.float32).reshape(-1, 1, 2) for v in views]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, k, d, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, image_size, None, None,
        flags=_flags(distortion_model, k_coefficients), criteria=criteria)
    n = 5 if distortion_model == "plumb_bob" else 8
    model = CameraModel(image_size[0], image_size[1], k, d.ravel()[:n], distortion_model, name=name)
    model = model.with_optimal_projection(alpha)
    std = std_in.ravel()
    std_intrinsics = dict(zip(["fx", "fy", "cx", "cy"] + _COEFF_NAMES[:n], map(float, std[:4 + n])))
    return CalibrationResult(model=model, rms_px=float(rms),
                             per_view_rms_px={v.name: float(e) for v, e in zip(views, per_view.ravel())},
                             std_intrinsics=std_intrinsics, views_used=len(views),
                             views_rejected=len(rejected_names or []), rejected_names=list(rejected_names or []))


def select_diverse(views: list[View], max_views: int) -> list[View]:
    """At most ``max_views`` views spread over board positions (greedy farthest point).

    A video holds many near-identical views; they add time but no information.
    The distance between two views is the RMS distance of their corners.
    """
    if len(views) <= max_views:
        return list(views)
    feats = np.stack([v.corners.ravel() for v in views])
    chosen = [0]
    dist = np.sqrt(np.mean((feats - feats[0]) ** 2, axis=1))
    while len(chosen) < max_views:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sqrt(np.mean((feats - feats[nxt]) ** 2, axis=1)))
    return [views[i] for i in sorted(chosen)]


class Calibrator:
    """Collects views from a stream of images, then calibrates."""

    def __init__(self, board: Board):
        self.board = board
        self.views: list[View] = []
        self.rejected: list[str] = []
        self.image_size: tuple[int, int] | None = None

    def add(self, name: str, mono8: np.ndarray) -> bool:
        """Look for the board in one image; True if it was found and kept."""
        size = (mono8.shape[1], mono8.shape[0])
        if self.image_size is None:
            self.image_size = size
        elif size != self.image_size:
            raise CalibrationError(f"{name} is {size[0]}x{size[1]}, earlier images are "
                                   f"{self.image_size[0]}x{self.image_size[1]}")
        corners = find_board(mono8, self.board)
        if corners is None:
            self.rejected.append(name)
            return False
        self.views.append(View(name, corners))
        return True

    def calibrate(self, *, max_views: int = 60, **kwargs) -> CalibrationResult:
        if self.image_size is None:
            raise CalibrationError("no images to calibrate from")
        views = select_diverse(self.views, max_views)
        return calibrate(views, self.image_size, self.board, rejected_names=self.rejected, **kwargs)
