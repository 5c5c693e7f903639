"""Exact rendering of the scene by inverse mapping of planar layers.

Raw pixels look along the rays of their *undistorted* normalised coordinates, so lens
distortion is exact and rectification with ``P = K`` returns the pinhole model of the truth.
Each layer is a textured plane ``z = Z`` met by the ray through the plane homography [1]_
(:func:`plane_homography`); analytic band-limited textures, bilinear sampling; layers
composited front to back with premultiplied alpha (Porter-Duff "over" [2]_) (:class:`Renderer`).

.. [1] R. Hartley, A. Zisserman, *Multiple View Geometry*, 2nd ed., CUP 2004, sec. 13.1.
.. [2] T. Porter, T. Duff, "Compositing digital images", SIGGRAPH 1984.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

from bladevib_ros.sim.dynamics import ModalResponse
from bladevib_ros.sim.platform import Platform


# -- camera ------------------------------------------------------------------

_RAYS_CACHE: dict = {}


@dataclass
class PinholeCamera:
    """Raw camera of a scene: K, plumb_bob D; rectified camera matrix P = [K | 0].

    Raw pixels look along the undistorted normalised ray ``n = (x, y, 1)``: plumb_bob is inverted
    by fixed-point iteration to 1e-12, once per camera, so distortion is applied exactly at
    render time.
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray

    @classmethod
    def from_scene(cls, scene: dict) -> PinholeCamera:
        w, h, cam = scene["width"], scene["height"], scene["camera"]
        f = (w / 2) / np.tan(np.radians(cam["hfov_deg"]) / 2)
        dx, dy = cam["principal_offset_px"]
        k = np.array([[f, 0, (w - 1) / 2 + dx], [0, f, (h - 1) / 2 + dy], [0, 0, 1.0]])
        return cls(w, h, k, np.asarray(cam["distortion"], float))

    @property
    def P(self) -> np.ndarray:
        return np.hstack([self.K, np.zeros((3, 1))])

    def distort_normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3 = self.D
        r2 = x * x + y * y
        g = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return x * g + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * g + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y

    def raw_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xd, yd = self.distort_normalised(x, y)
        return self.K[0, 0] * xd + self.K[0, 2], self.K[1, 1] * yd + self.K[1, 2]

    def pixel_rays(self) -> np.ndarray:
        """[H, W, 2] undistorted normalised coordinates of every raw pixel centre (cached per camera)."""
        key = (self.width, self.height, self.K.tobytes(), self.D.tobytes())
        if key not in _RAYS_CACHE:
            _RAYS_CACHE.clear()  # one camera at a time: a 4K grid is 130 MB
            _RAYS_CACHE[key] = self._invert_distortion()
        return _RAYS_CACHE[key]

    def _invert_distortion(self) -> np.ndarray:
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(float)
        xd = (u - self.K[0, 2]) / self.K[0, 0]
        yd = (v - self.K[1, 2]) / self.K[1, 1]
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2, k3 = self.D
        for _ in range(100):  # fixed point x = (x_d - tangential) / radial; contraction ~2|k1| r^2
            r2 = x * x + y * y
            g = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x_new = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / g
            y_new = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / g
            step = max(np.abs(x_new - x).max(), np.abs(y_new - y).max())
            x, y = x_new, y_new
            if step < 1e-15:
                break
        ex, ey = self.distort_normalised(x, y)
        if max(np.abs(ex - xd).max(), np.abs(ey - yd).max()) > 1e-12:
            raise ValueError("lens distortion is not invertible over the image (fold inside the field of view)")
        return np.dstack([x, y])

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """[..., 2] rectified pixel (P) of camera-frame points [..., 3]."""
        z = pts_cam[..., 2]
        return np.stack([self.K[0, 0] * pts_cam[..., 0] / z + self.K[0, 2],
                         self.K[1, 1] * pts_cam[..., 1] / z + self.K[1, 2]], -1)


def plane_homography(depth_m: float, centre: np.ndarray, r_w_cam: np.ndarray) -> np.ndarray:
    """Map normalised ray (x, y, 1) to plane coordinates (X, Y, 1) on z = depth (see module doc).

    For camera centre ``c`` and rotation ``R`` the ray meets the plane at ``X = H n / (H n)_3``::

        H = [[Z - c_z, 0, c_x], [0, Z - c_z, c_y], [0, 0, 1]] R,

    composed with the texel affine map.
    """
    a = np.array([[depth_m - centre[2], 0, centre[0]], [0, depth_m - centre[2], centre[1]], [0, 0, 1.0]])
    return a @ r_w_cam


# -- textures ----------------------------------------------------------------

def _phi(x: np.ndarray) -> np.ndarray:
    """Standard normal CDF: the profile of an edge blurred by a Gaussian."""
    return 0.5 * (1 + erf(x / np.sqrt(2)))


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """Zero-mean unit-variance smooth random field with correlation length ``cell`` texels."""
    small = (max(2, int(shape[0] / cell) + 2), max(2, int(shape[1] / cell) + 2))
    field = cv2.resize(rng.standard_normal(small).astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    sigma = max(cell / 4, 0.8)
    field = cv2.GaussianBlur(field, (0, 0), sigma)
    return (field - field.mean()) / (field.std() + 1e-12)


def _premultiplied(shade: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """[rows, cols, 2] float32 texture (intensity * alpha, alpha)."""
    tex = np.empty(alpha.shape + (2,), np.float32)
    tex[..., 0] = shade * alpha
    tex[..., 1] = alpha
    return tex


@dataclass
class Layer:
    """A textured plane: texture [rows, cols, 2] = (premultiplied intensity, alpha) or [rows, cols]."""

    depth_m: float
    texture: np.ndarray
    plane_to_texel: np.ndarray  # 3x3 affine (X, Y, 1) -> (col, row, 1)
    extent_xy_m: np.ndarray  # [k, 2] outline of the textured region in plane coordinates


class BladeLayer(Layer):
    """The blade in material coordinates: rows = span s, cols = chord c (leading edge at -c)."""

    def __init__(self, scene: dict, camera: PinholeCamera, rng: np.random.Generator, supersample: int):
        b = scene["blade"]
        self.depth_m = float(scene["stand_off_m"])
        f = camera.K[0, 0]
        self.texel_m = self.depth_m / (f * supersample)
        self.length_m = float(b["length_m"])
        self.root = np.asarray(b["root_xy_m"], float)
        a = np.radians(b["angle_deg"])
        self.e_span = np.array([np.sin(a), np.cos(a)])  # plane (X, Y) of increasing s
        self.e_chord = np.array([np.cos(a), -np.sin(a)])  # deflection direction (+c)
        cr, ct, lead = float(b["chord_root_m"]), float(b["chord_tip_m"]), float(b["leading_fraction"])
        self.chord = lambda s: cr + (ct - cr) * s / self.length_m
        self.lead = lead
        # span range visible from the nominal pose, generously widened for drift
        y_top = -camera.K[1, 2] / f * self.depth_m
        y_bot = (camera.height - camera.K[1, 2]) / f * self.depth_m
        margin = 0.35 * (y_bot - y_top)
        s0 = max(0.0, (y_top - margin - self.root[1]) / self.e_span[1])
        s1 = self.length_m + 0.1
        c0, c1 = -lead * cr - 0.15, (1 - lead) * cr + 0.15
        self.s0_m, self.c0_m = s0, c0
        rows, cols = int(np.ceil((s1 - s0) / self.texel_m)) + 1, int(np.ceil((c1 - c0) / self.texel_m)) + 1
        self.s_grid = s0 + np.arange(rows) * self.texel_m
        s = self.s_grid[:, None]
        c = c0 + np.arange(cols)[None, :] * self.texel_m
        sigma = float(b["edge_blur_px"]) * self.depth_m / f
        slope_le = lead * (ct - cr) / self.length_m  # d(-c_le)/ds
        slope_te = (1 - lead) * (ct - cr) / self.length_m
        d_le = (c + lead * self.chord(s)) / np.hypot(1, slope_le)
        d_te = ((1 - lead) * self.chord(s) - c) / np.hypot(1, slope_te)
        d_tip = self.length_m - s
        alpha = _phi(d_le / sigma) * _phi(d_te / sigma) * _phi(d_tip / sigma)
        # faint soiling, faded out near the edges so that each edge stays a clean step
        # over +-3 px, and sparse erosion pits / debris behind the leading edge
        # (what a template on the edge can lock on along the span)
        dist = np.minimum(np.minimum(d_le, d_te), d_tip)
        inner = np.clip((dist - 0.03) / 0.06, 0, 1)
        soil = _smooth_noise(rng, alpha.shape, 0.15 / self.texel_m)
        shade = float(b["brightness"]) * (1 + float(b["soiling"]) * soil * inner)
        px_m = self.depth_m / f
        for _ in range(int(round(float(b["spots_per_m"]) * (s1 - s0)))):
            ss_ = rng.uniform(s0, self.length_m - 0.1)
            # leading-edge erosion concentrates within ~0.25 m of the edge; debris anywhere
            behind = rng.uniform(0.05, 0.25) if rng.uniform() < 0.7 else rng.uniform(0.06, 0.8) * self.chord(ss_)
            cc = -lead * self.chord(ss_) + behind
            sigma_spot = rng.uniform(0.9, 2.0) * px_m
            depth = rng.uniform(-0.10, 0.14)
            r0, r1 = (int(np.clip((v - s0) / self.texel_m, 0, rows)) for v in (ss_ - 5 * sigma_spot, ss_ + 5 * sigma_spot))
            k0, k1 = (int(np.clip((v - c0) / self.texel_m, 0, cols)) for v in (cc - 5 * sigma_spot, cc + 5 * sigma_spot))
            g = np.exp(-0.5 * ((s[r0:r1] - ss_) ** 2 + (c[:, k0:k1] - cc) ** 2) / sigma_spot**2)
            shade[r0:r1, k0:k1] *= 1 - depth * g * inner[r0:r1, k0:k1]
        self.texture = _premultiplied(shade, alpha)
        # plane (X, Y) -> material (s, c) -> texel (col, row)
        to_sc = np.array([[*self.e_span, -self.e_span @ self.root], [*self.e_chord, -self.e_chord @ self.root], [0, 0, 1.0]])
        to_tex = np.array([[0, 1 / self.texel_m, -c0 / self.texel_m], [1 / self.texel_m, 0, -s0 / self.texel_m], [0, 0, 1.0]])
        self.plane_to_texel = to_tex @ to_sc
        corners_sc = [(s0, c0), (s1, c0), (s1, c1), (s0, c1)]
        self.extent_xy_m = np.array([self.root + s_ * self.e_span + c_ * self.e_chord for s_, c_ in corners_sc])

    def leading_edge_xy(self, span_m: np.ndarray) -> np.ndarray:
        """[n, 2] plane coordinates of the undeformed leading edge at spans ``span_m``."""
        span_m = np.asarray(span_m, float)[:, None]
        return self.root + span_m * self.e_span + (-self.lead * self.chord(span_m)) * self.e_chord


class TowerLayer(Layer):
    """Tower (vertical cylinder seen as a band) with flanges and natural features incl. F1/F2."""

    def __init__(self, scene: dict, camera: PinholeCamera, rng: np.random.Generator, supersample: int):
        t, b = scene["tower"], scene["blade"]
        self.depth_m = float(scene["stand_off_m"]) + float(t["depth_offset_m"])
        f = camera.K[0, 0]
        self.texel_m = self.depth_m / (f * supersample)
        xt, radius = float(t["x_m"]), float(t["diameter_m"]) / 2
        y_top = -camera.K[1, 2] / f * self.depth_m
        y_bot = (camera.height - camera.K[1, 2]) / f * self.depth_m
        margin = 0.35 * (y_bot - y_top)
        x0, y0 = xt - radius - 0.1, y_top - margin
        cols = int(np.ceil((2 * radius + 0.2) / self.texel_m)) + 1
        rows = int(np.ceil((y_bot - y_top + 2 * margin) / self.texel_m)) + 1
        x = x0 + np.arange(cols)[None, :] * self.texel_m
        y = y0 + np.arange(rows)[:, None] * self.texel_m
        sigma = float(b["edge_blur_px"]) * self.depth_m / f
        alpha = np.broadcast_to(_phi((radius - np.abs(x - xt)) / sigma), (rows, cols))
        # Lambertian cylinder lit from the camera side, never darker than 55 %
        lam = np.sqrt(np.clip(1 - ((x - xt) / radius) ** 2, 0, 1))
        shade = float(t["brightness"]) * (0.55 + 0.45 * lam) * np.ones((rows, 1))
        px_m = self.depth_m / f
        for fy in t["flanges_y_m"]:
            shade *= 1 - 0.22 * np.exp(-0.5 * ((y - fy) / (1.2 * px_m)) ** 2)
        feats = [(fx, fy, 3.5 * px_m, 0.55) for fx, fy in scene["points"]["fixed_xy_m"]]
        for _ in range(int(t["features"])):
            feats.append((rng.uniform(xt - 0.85 * radius, xt + 0.85 * radius), rng.uniform(y_top - margin, y_bot + margin),
                          rng.uniform(1.5, 5.0) * px_m, rng.uniform(-0.35, 0.3)))
        for fx, fy, fs, depth in feats:  # Gaussian stains/bolts darken (depth > 0) or lighten the paint
            c0, c1 = (max(0, int((v - x0) / self.texel_m)) for v in (fx - 5 * fs, fx + 5 * fs + 2 * self.texel_m))
            r0, r1 = (max(0, int((v - y0) / self.texel_m)) for v in (fy - 5 * fs, fy + 5 * fs + 2 * self.texel_m))
            g = np.exp(-0.5 * ((x[:, c0:c1] - fx) ** 2 + (y[r0:r1] - fy) ** 2) / fs**2)
            shade[r0:r1, c0:c1] *= 1 - depth * g
        self.texture = _premultiplied(shade, alpha)
        self.plane_to_texel = np.array([[1 / self.texel_m, 0, -x0 / self.texel_m], [0, 1 / self.texel_m, -y0 / self.texel_m], [0, 0, 1.0]])
        x1, y1 = x0 + (cols - 1) * self.texel_m, y0 + (rows - 1) * self.texel_m
        self.extent_xy_m = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


class ClutterLayer(Layer):
    """Opaque "photographic" background: fractal terrain with trees and buildings."""

    def __init__(self, scene: dict, camera: PinholeCamera, rng: np.random.Generator, supersample: int):
        bg = scene["background"]
        self.depth_m = float(bg["depth_m"])
        f = camera.K[0, 0]
        self.texel_m = self.depth_m / (f * supersample)
        half_w = (camera.width / 2) / f * self.depth_m * 1.45
        half_h = (camera.height / 2) / f * self.depth_m * 1.45
        cols, rows = int(2 * half_w / self.texel_m) + 1, int(2 * half_h / self.texel_m) + 1
        img = np.zeros((rows, cols), np.float32)
        for k, cell in enumerate((3, 6, 12, 24, 48, 96, 192)):
            img += (0.5 ** (0.6 * (6 - k))) * _smooth_noise(rng, (rows, cols), cell * supersample / 2)
        img = img / img.std()
        yy, xx = np.mgrid[0:rows, 0:cols]
        for _ in range(160):  # tree crowns: dark soft ellipses
            cx, cy = rng.uniform(0, cols), rng.uniform(0, rows)
            ax, ay = rng.uniform(4, 30) * supersample, rng.uniform(4, 30) * supersample
            sl = (slice(max(0, int(cy - 3 * ay)), int(cy + 3 * ay)), slice(max(0, int(cx - 3 * ax)), int(cx + 3 * ax)))
            img[sl] -= 1.2 * np.exp(-0.5 * (((xx[sl] - cx) / ax) ** 2 + ((yy[sl] - cy) / ay) ** 2)).astype(np.float32)
        for _ in range(40):  # buildings and fields: hard-edged bright rectangles
            x0, y0 = int(rng.uniform(0, cols)), int(rng.uniform(0, rows))
            w, h = int(rng.uniform(8, 60) * supersample), int(rng.uniform(6, 40) * supersample)
            img[y0 : y0 + h, x0 : x0 + w] += rng.uniform(0.6, 1.6)
        img = cv2.GaussianBlur(img, (0, 0), 0.5 * supersample)  # band-limit to the output Nyquist
        img = float(bg["brightness"]) * 0.6 * (1 + float(bg["contrast"]) * img / img.std())
        self.texture = np.clip(img, 0.02, 1.2).astype(np.float32)
        self.plane_to_texel = np.array([[1 / self.texel_m, 0, half_w / self.texel_m], [0, 1 / self.texel_m, half_h / self.texel_m], [0, 0, 1.0]])
        self.extent_xy_m = np.array([(-half_w, -half_h), (half_w, -half_h), (half_w, half_h), (-half_w, half_h)])


# -- renderer ----------------------------------------------------------------

class Renderer:
    """Radiance images (float32, ~0..1) of a scene at any session time.

    The textures are analytic functions (erf edges, Gaussian features) tabulated at
    ``supersample`` texels per image pixel and band-limited below the output Nyquist
    frequency, so bilinear sampling (cv2.remap) reproduces them. A blade deflection
    ``u(s, t)`` along the chord direction is rendered exactly by sampling the blade texture
    (material coordinates: span ``s``, chord ``c``) at ``c - u(s, t)``: every span station is
    locally a rigid translation, so each blade point's truth is well defined.
    """

    def __init__(self, scene: dict, platform: Platform, modal: ModalResponse, rng: np.random.Generator,
                 supersample: int = 4):
        self.scene = scene
        self.camera = PinholeCamera.from_scene(scene)
        self.platform, self.modal = platform, modal
        self.rays = self.camera.pixel_rays()
        self.blade = BladeLayer(scene, self.camera, rng, supersample)
        self.tower = TowerLayer(scene, self.camera, rng, supersample)
        bg = scene["background"]
        self.clutter = ClutterLayer(scene, self.camera, rng, 2) if bg["kind"] == "cluttered" else None
        self._xi_table = self.blade.s_grid / self.blade.length_m
        self._shapes_table = modal.shapes(self._xi_table)  # [rows, modes]
        self._rx = np.ascontiguousarray(self.rays[..., 0], dtype=np.float32)
        self._ry = np.ascontiguousarray(self.rays[..., 1], dtype=np.float32)
        self._zeros = np.zeros_like(self._rx)

    def _roi(self, layer: Layer, centre: np.ndarray, r_w_cam: np.ndarray) -> tuple[slice, slice] | None:
        """Raw-pixel bounding box of a layer's textured region (4 px margin), or None if unseen."""
        outline = layer.extent_xy_m
        dense = np.concatenate([np.linspace(outline[i], outline[(i + 1) % len(outline)], 24) for i in range(len(outline))])
        pts = np.column_stack([dense, np.full(len(dense), layer.depth_m)]) - centre
        cam = pts @ r_w_cam  # world -> camera: R^T p
        u, v = self.camera.raw_pixels(cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2])
        x0, x1 = int(max(0, np.floor(u.min()) - 4)), int(min(self.camera.width, np.ceil(u.max()) + 5))
        y0, y1 = int(max(0, np.floor(v.min()) - 4)), int(min(self.camera.height, np.ceil(v.max()) + 5))
        if x1 <= x0 or y1 <= y0:
            return None
        return slice(y0, y1), slice(x0, x1)

    def _sample(self, layer: Layer, centre, r_w_cam, roi, deflection_texel: np.ndarray | None = None) -> np.ndarray:
        """Texture of ``layer`` seen by the raw pixels ``roi`` (bilinear, outside the texture: transparent)."""
        g = (layer.plane_to_texel @ plane_homography(layer.depth_m, centre, r_w_cam)).astype(np.float32)
        x, y = self._rx[roi], self._ry[roi]
        # texel = (g0 . n) / (g2 . n) per pixel, in float32 (texel error < 1e-3, i.e. < 3e-4 px)
        w = x * g[2, 0]
        w += y * g[2, 1]
        w += g[2, 2]
        np.reciprocal(w, out=w)
        mx = x * g[0, 0]
        mx += y * g[0, 1]
        mx += g[0, 2]
        mx *= w
        my = x * g[1, 0]
        my += y * g[1, 1]
        my += g[1, 2]
        my *= w
        if deflection_texel is not None:
            # c_material = c_plane - u(s): look the deflection up at each pixel's span row
            table = deflection_texel.astype(np.float32)[None, :]
            mx -= cv2.remap(table, my, self._zeros[roi], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return cv2.remap(layer.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _sky(self, r_w_cam: np.ndarray) -> np.ndarray:
        """Plain sky: brightness falling off with elevation of the ray (computed coarsely, it is smooth)."""
        bg = self.scene["background"]
        step = 8
        rays = self.rays[::step, ::step]
        d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], -1) @ r_w_cam.T
        world_up = np.array([0.0, -1.0, 0.0])  # world y points down
        elev = (d @ world_up) / np.linalg.norm(d, axis=-1)
        coarse = (float(bg["brightness"]) * (1 - float(bg["gradient"]) * elev)).astype(np.float32)
        return cv2.resize(coarse, (self.camera.width, self.camera.height), interpolation=cv2.INTER_LINEAR)

    def radiance(self, t_s: float, sub_times_s: np.ndarray | None = None) -> np.ndarray:
        """Scene radiance [H, W] float32 at ``t_s``; the blade averaged over ``sub_times_s``.

        The blade is what moves within an exposure (up to ~0.3 px at 4 ms); its
        premultiplied layer is averaged over the sub-times and composited over
        the static layers taken at the exposure centre, which is exact while
        those stand still. Their own motion within an exposure (hover drift and
        attitude rates: < 0.15 px) is not blurred, which keeps them to one pass.
        """
        sub = np.array([t_s] if sub_times_s is None else sub_times_s, float)
        centres, rots = self.platform.camera_pose(np.append(sub, t_s))
        if self.clutter is None:
            img = self._sky(rots[-1])
        else:
            img = self._sample(self.clutter, centres[-1], rots[-1], (slice(None), slice(None)))
        # static layers at the exposure centre; the vibrating blade over the exposure
        roi = self._roi(self.tower, centres[-1], rots[-1])
        if roi is not None:
            t = self._sample(self.tower, centres[-1], rots[-1], roi)
            img[roi] = t[..., 0] + (1 - t[..., 1]) * img[roi]
        u_tex = (self.modal.q_mm(sub) @ self._shapes_table.T) / 1000.0 / self.blade.texel_m
        rois = [r for r in (self._roi(self.blade, c, rot) for c, rot in zip(centres[:-1], rots[:-1])) if r is not None]
        if rois:
            roi = (slice(min(r[0].start for r in rois), max(r[0].stop for r in rois)),
                   slice(min(r[1].start for r in rois), max(r[1].stop for r in rois)))
            acc = self._sample(self.blade, centres[0], rots[0], roi, u_tex[0])
            for j in range(1, len(sub)):
                acc += self._sample(self.blade, centres[j], rots[j], roi, u_tex[j])
            if len(sub) > 1:
                acc /= len(sub)
            img[roi] = acc[..., 0] + (1 - acc[..., 1]) * img[roi]
        return img

    def exposure(self, t_s: float) -> np.ndarray:
        """Radiance integrated over the exposure centred on ``t_s`` (midpoint rule: motion blur)."""
        sensor = self.scene["sensor"]
        k, exp_s = int(sensor["blur_samples"]), float(sensor["exposure_s"])
        if k == 1 or exp_s <= 0:
            return self.radiance(t_s)
        return self.radiance(t_s, t_s + exp_s * ((np.arange(k) + 0.5) / k - 0.5))
