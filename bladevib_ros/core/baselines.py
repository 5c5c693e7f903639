"""Baseline point trackers for the benchmark, as compared in the literature on UAV vision SHM.

One interface: ``init(grey, points)`` then ``update(grey) -> (xy [n, 2], valid [n])``,
positions in px in points.yaml's convention (pixel centres at integers):
:class:`PyramidalLK` (Shi–Tomasi corners, pyramidal Lucas–Kanade, Bouguet 2001; median
corner motion), :class:`HSVMatch` (hue–saturation back-projection and mean shift),
:class:`NCCMatch` (normalised cross-correlation, 3-point parabolic sub-pixel peak),
:class:`OpenCVTracker` (CSRT or KCF from opencv-contrib, KCF with ``detect_thresh = 0``,
which otherwise freezes; :func:`opencv_available`).
"""
from __future__ import annotations

import cv2
import numpy as np

from bladevib_ros.core.subpixel import crop_replicate, parabolic_peak
from bladevib_ros.core.types import PointsConfig


class PyramidalLK:
    name = "pyramidal LK (corners)"

    def __init__(self, max_corners: int = 20, levels: int = 3, win_px: int = 21):
        self.max_corners, self.levels, self.win = max_corners, levels, (win_px, win_px)

    def init(self, grey: np.ndarray, points: PointsConfig) -> None:
        self.prev = grey
        self.xy = np.array([[p.x, p.y] for p in points.points], float)
        self.corners = []
        for p in points.points:
            mask = np.zeros_like(grey)
            x0, y0 = int(round(p.x - p.width_px / 2)), int(round(p.y - p.height_px / 2))
            mask[max(0, y0):y0 + p.height_px, max(0, x0):x0 + p.width_px] = 255
            c = cv2.goodFeaturesToTrack(grey, self.max_corners, 0.01, 3, mask=mask)
            if c is not None:
                c = cv2.cornerSubPix(grey, c.astype(np.float32), (3, 3), (-1, -1),
                                     (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-3))
            self.corners.append(np.zeros((0, 1, 2), np.float32) if c is None else c)

    def update(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        valid = np.zeros(len(self.xy), bool)
        for i, c in enumerate(self.corners):
            if len(c) == 0:
                continue
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(self.prev, grey, c, None, winSize=self.win, maxLevel=self.levels,
                                                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-3))
            ok = st.ravel() == 1
            if ok.any():
                self.xy[i] += np.median((nxt - c)[ok, 0], axis=0)
                self.corners[i] = nxt[ok]
                valid[i] = True
        self.prev = grey
        return self.xy.copy(), valid


class NCCMatch:
    name = "NCC template, parabolic peak"

    def __init__(self, search_factor: float = 1.0):
        self.search_factor = search_factor

    def init(self, grey: np.ndarray, points: PointsConfig) -> None:
        self.xy = np.array([[p.x, p.y] for p in points.points], float)
        self.templates = [cv2.getRectSubPix(grey, (p.width_px, p.height_px), (p.x, p.y)).astype(np.float32)
                          for p in points.points]

    def update(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = grey.astype(np.float32)
        valid = np.zeros(len(self.xy), bool)
        for i, t in enumerate(self.templates):
            h, w = t.shape
            r = int(np.ceil(self.search_factor * max(w, h) / 2))
            x0 = int(round(self.xy[i, 0] - (w - 1) / 2)) - r
            y0 = int(round(self.xy[i, 1] - (h - 1) / 2)) - r
            area = crop_replicate(g, x0, y0, x0 + w + 2 * r, y0 + h + 2 * r)
            score = cv2.matchTemplate(area, t, cv2.TM_CCOEFF_NORMED)
            iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
            dy, dx = parabolic_peak(score, iy, ix)
            self.xy[i] = (x0 + ix + dx + (w - 1) / 2, y0 + iy + dy + (h - 1) / 2)
            valid[i] = score[iy, ix] > 0.5
        return self.xy.copy(), valid


class HSVMatch:
    name = "HSV colour matching"

    def __init__(self, bins: int = 32, search_factor: float = 1.0):
        self.bins, self.search_factor = bins, search_factor

    @staticmethod
    def _hsv(img: np.ndarray) -> np.ndarray:
        bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)

    def init(self, img: np.ndarray, points: PointsConfig) -> None:
        self.xy = np.array([[p.x, p.y] for p in points.points], float)
        self.sizes = [(p.width_px, p.height_px) for p in points.points]
        if img.ndim == 2:
            self.channels, self.hist_size, self.ranges = [2], [self.bins], [0, 256]
        else:
            self.channels, self.hist_size, self.ranges = [0, 1], [30, 32], [0, 180, 0, 256]
        hsv = self._hsv(img)
        self.hists = []
        for p in points.points:
            patch = cv2.getRectSubPix(hsv, (p.width_px, p.height_px), (p.x, p.y))
            hist = cv2.calcHist([patch], self.channels, None, self.hist_size, self.ranges)
            self.hists.append(cv2.normalize(hist, None, 0, 255, cv2.NORM_MINMAX))

    def update(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hsv = self._hsv(img)
        valid = np.zeros(len(self.xy), bool)
        for i, (hist, (w, h)) in enumerate(zip(self.hists, self.sizes)):
            x0 = int(round(self.xy[i, 0] - (w - 1) / 2 - self.search_factor * w / 2))
            y0 = int(round(self.xy[i, 1] - (h - 1) / 2 - self.search_factor * h / 2))
            ww, hh = int(w * (1 + self.search_factor)), int(h * (1 + self.search_factor))
            area = np.ascontiguousarray(_crop_replicate_colour(hsv, x0, y0, x0 + ww, y0 + hh))
            like = cv2.calcBackProject([area], self.channels, hist, self.ranges, 1).astype(np.float32)
            # centroid of the likelihood within a template-sized window (mean shift, a few steps)
            cx, cy = (ww - 1) / 2, (hh - 1) / 2
            for _ in range(5):
                wx0, wy0 = int(round(cx - (w - 1) / 2)), int(round(cy - (h - 1) / 2))
                win = like[max(0, wy0):wy0 + h, max(0, wx0):wx0 + w]
                m = cv2.moments(win)
                if m["m00"] <= 0:
                    break
                cx, cy = max(0, wx0) + m["m10"] / m["m00"], max(0, wy0) + m["m01"] / m["m00"]
            else:
                valid[i] = True
            self.xy[i] = (x0 + cx, y0 + cy)
        return self.xy.copy(), valid


def _crop_replicate_colour(img: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    hh, ww = img.shape[:2]
    ys = np.clip(np.arange(y0, y1), 0, hh - 1)
    xs = np.clip(np.arange(x0, x1), 0, ww - 1)
    return img[np.ix_(ys, xs)]


def opencv_available(kind: str) -> bool:
    """Whether cv2 has the contrib tracker ``kind`` ("CSRT" or "KCF")."""
    return hasattr(cv2, f"Tracker{kind}_create") or hasattr(cv2, f"Tracker{kind}")


class OpenCVTracker:
    """cv2 CSRT / KCF per point (integer boxes: the box centre is the position)."""

    def __init__(self, kind: str = "CSRT"):
        if not opencv_available(kind):
            raise RuntimeError(f"this OpenCV has no Tracker{kind} (needs opencv-contrib-python-headless)")
        self.kind = kind
        self.name = f"OpenCV {kind}"

    def _create(self):
        factory = getattr(cv2, f"Tracker{self.kind}_create", None) or getattr(cv2, f"Tracker{self.kind}").create
        if self.kind == "KCF":
            params = cv2.TrackerKCF_Params()
            params.detect_thresh = 0.0
            return factory(params)
        return factory()

    def init(self, grey: np.ndarray, points: PointsConfig) -> None:
        bgr = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        self.trackers = []
        self.xy = np.array([[p.x, p.y] for p in points.points], float)
        for p in points.points:
            t = self._create()
            t.init(bgr, (int(round(p.x - (p.width_px - 1) / 2)), int(round(p.y - (p.height_px - 1) / 2)),
                         p.width_px, p.height_px))
            self.trackers.append(t)

    def update(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        bgr = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        valid = np.zeros(len(self.trackers), bool)
        for i, t in enumerate(self.trackers):
            ok, (x, y, w, h) = t.update(bgr)
            if ok:
                self.xy[i] = (x + (w - 1) / 2, y + (h - 1) / 2)
                valid[i] = True
        return self.xy.copy(), valid
