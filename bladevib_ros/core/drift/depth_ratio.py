"""Depth ratio (parallax): the fixed points' depth over the blade's, measured or given, and the similarity
of the fixed points' plane carried to the blade's."""
from __future__ import annotations

import math

import numpy as np

from bladevib_ros.core.drift.motion_parallax import KnownRatio, ParallaxRatio
from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.drift.state import Intrinsics, Pose, Reference


class GatedMean:
    """Mean of many noisy readings of one constant, readings far from their median left out.

    A reading enters the mean if |z - m| <= max(k * 1.4826 MAD, rel_floor * |m|), m the
    median of the readings so far and MAD their median absolute deviation (1.4826 MAD
    is the standard deviation of Gaussian noise). m and the mean are recomputed over
    the kept readings (the last ``keep``) at n = 1, 2, 4, ... and then every ``refresh``
    readings, so a wrong reading that came first is left out once the right ones
    outnumber it; in between a reading is judged against the last m. The median alone
    would do, but its noise is 1.25 times the mean's.
    """

    def __init__(self, k: float = 5.0, rel_floor: float = 0.01, keep: int = 36000, refresh: int = 256):
        self.k, self.rel_floor, self.keep, self.refresh = k, rel_floor, keep, refresh
        self._z = np.empty(keep)
        self.n = 0  # readings seen
        self.n_used = 0  # ... of which in the mean
        self._sum = 0.0
        self._median = self._gate = math.nan

    @property
    def mean(self) -> float | None:
        return self._sum / self.n_used if self.n_used else None

    def add(self, z: float) -> bool:
        """Adds one reading; returns whether it is in the mean (False: an outlier)."""
        self._z[self.n % self.keep] = z
        self.n += 1
        if self.n & (self.n - 1) == 0 or self.n % self.refresh == 0:
            self._recompute()
            return abs(z - self._median) <= self._gate
        if abs(z - self._median) > self._gate:
            return False
        self._sum += z
        self.n_used += 1
        return True

    def _recompute(self) -> None:
        z = self._z[:min(self.n, self.keep)]
        self._median = float(np.median(z))
        mad = float(np.median(np.abs(z - self._median)))
        self._gate = max(self.k * 1.4826 * mad, self.rel_floor * abs(self._median))
        used = z[np.abs(z - self._median) <= self._gate]
        self._sum, self.n_used = float(used.sum()), len(used)




class DepthRatio:
    """Z_F / Z_P for the blade at depth Z_P in front of fixed points at Z_F.

    The similarity of the fixed points is exact for points in their plane. Under UAV
    translation tau the blade moves by f tau / Z_P, not f tau / Z_F: once the swing is
    de-rotated, the fixed points' similarity is made of tau and the twist only, so it is
    carried to the blade's depth (:meth:`blade_plane`). ``depth_ratio`` 1 (the study's
    assumption) adds nothing; 0 measures it (:attr:`measured`): the fixed points' depth
    from their known spacing, the blade's from the rangefinder, or without the spacing the
    ratio from the motion parallax (:class:`~.motion_parallax.ParallaxRatio`; ``parallax_ratio``: that
    ratio already measured over the whole record, in use from the first frame). The de-rotation
    itself is exact at any depth.
    """

    def __init__(self, params: DriftParams, intrinsics: Intrinsics, ref: Reference, fixed_idx: np.ndarray,
                 blade_idx: np.ndarray, reference_length_mm: float | None, fixed_valid: np.ndarray,
                 parallax_ratio: float | None = None):
        self.given = params.depth_ratio  # 0: measured
        self.blade_range_m = params.blade_range_m
        self.hover_normal = params.plane_normal == "hover"
        self.intrinsics = intrinsics
        self.ref = ref
        self.blade_idx = blade_idx
        self.hover_axis = np.zeros(3)  # sum of the optical axes so far, in reference axes (for_pose) ...
        self.n_axis = 0  # ... over this many frames
        self.z_fixed_m = None  # measured: the fixed points' depth in the reference frame ...
        if reference_length_mm is not None and len(fixed_idx) >= 2 and fixed_valid[:2].all():
            spacing_px = float(np.hypot(*(ref.pts[fixed_idx[0]] - ref.pts[fixed_idx[1]])))
            self.z_fixed_m = intrinsics.f_px * reference_length_mm / 1000.0 / spacing_px
        # without the fixed points' spacing: from the translation seen at both depths (telemetry de-rotation)
        self.parallax = None
        if self.given == 0 and reference_length_mm is None and len(blade_idx):
            self.parallax = (ParallaxRatio(intrinsics.pp, ref.pivot, ref.pts[blade_idx]) if parallax_ratio is None
                             else KnownRatio(parallax_ratio))
        self.z_blade = GatedMean()  # ... and the mean of the blade's

    @property
    def measured(self) -> float | None:
        """Z_F / Z_P of the reference frame as measured so far (``depth_ratio`` 0; None: not measurable).

        Eq. 2 read the other way gives the fixed points' depth, Z_F = f L / ||F1_0 - F2_0||
        (their segment square to the view, as Eq. 2 assumes); the blade's is its range. A
        rangefinder's noise is tenths of a per cent of the range, and the ratio's error times
        the fixed points' drift is an error of the displacement, so Z_P is the mean
        over the frames of range_i - Z_F (s_i - 1), each range moved back to the reference
        by the fixed points' scale s_i = Z_i / Z_0 (the range change, which they measure to
        a millimetre). Readings far from the median are left out (:class:`GatedMean`): one
        0 from a rangefinder in 600 frames would move the ratio by 0.17 %. Without a
        rangefinder, ``blade_range_m``. Without ``reference_length_mm``, the motion parallax's
        ratio (:class:`~.motion_parallax.ParallaxRatio`, None until its gate passes).
        """
        if self.parallax is not None:
            return self.parallax.ratio
        if self.z_fixed_m is None:
            return None
        if self.z_blade.n_used:
            return self.z_fixed_m / self.z_blade.mean
        return self.z_fixed_m / self.blade_range_m if self.blade_range_m > 0 else None

    @property
    def value(self) -> float:
        """The depth ratio in use: the parameter, else :attr:`measured` (1 until it is known)."""
        if self.given > 0:
            return self.given
        measured = self.measured
        return 1.0 if measured is None else measured

    def add(self, pose: Pose | None, log_s: float | None) -> bool:
        """Adds this frame's blade depth of the reference frame to :attr:`measured`'s mean; False if it is
        an outlier (a beam that hit the tower or the ground, a rangefinder's 0)."""
        if self.z_fixed_m is None or pose is None or pose.range_m is None or log_s is None:
            return True
        return self.z_blade.add(pose.range_m - self.z_fixed_m * (math.exp(log_s) - 1.0))

    def plane_normal_ref(self) -> np.ndarray:
        """The planes' unit normal in the reference camera's axes (``plane_normal``): the hover's mean
        optical axis so far (:meth:`for_pose`), else the reference's own."""
        if self.hover_normal and self.n_axis:
            return self.hover_axis / math.sqrt(float(self.hover_axis @ self.hover_axis))
        return np.array([0.0, 0.0, 1.0])

    def for_pose(self, pose: Pose) -> float:
        """Z_F / Z_P: depth of the fixed points over that of the blade, in the reference camera.

        ``depth_ratio`` r = d_F / d_P is the ratio of the distances of the tower and blade
        planes along the direction from which the UAV faces them (``plane_normal``). The
        reference (first) frame is one sample of the hover's yaw/pitch wander, not that
        direction: a point on the ray m = K^-1 (u, v, 1) of the reference camera lies at
        depth Z = d / (n . m) on a plane of unit normal n (reference camera axes), so

            Z_F / Z_P = r (n . m_P) / (n . m_F),

        m_P, m_F the rays of the blade points' and the fixed points' centroids, n the hover's
        mean optical axis (the running mean of R_ref^T R_i e_z: the relative attitude is
        good to hundredths of a degree, the absolute heading is not). With n = e_z (the
        reference camera facing the planes), a tower metres beside the blade and a reference
        camera yawed half a degree off the mean view put the ratio tenths of a per cent off:
        times the sideways drift, an error that follows the drift.
        One ratio for all blade points: across the image height the similarity's rotation
        already carries the fixed plane's depth gradient. The mean is causal (the first
        frames use n ~ e_z, while the drift from the reference is still small) and
        converges over the wander's seconds. The reference camera's offset along n from the
        mean position would change r by (r - 1) delta / Z_P (hundredths of a per cent), but the running
        mean of a slow range drift scatters by more than that: it is left out.
        """
        measured = self.given == 0.0
        if not self.hover_normal and not measured:
            return self.given
        if pose.rot_ref_from_i is not None:
            self.hover_axis += pose.rot_ref_from_i[:, 2]  # camera i's optical axis in reference axes
            self.n_axis += 1
        n = self.plane_normal_ref()
        K_inv = self.intrinsics.K_inv
        ray_p = K_inv @ np.append(self.ref.pts[self.blade_idx].mean(axis=0), 1.0)
        if measured and self.parallax is not None:  # measured in the reference frame's image, as it is used
            return self.value
        if measured:
            # Z_F is measured on the fixed points' own rays, the range along the optical axis (e_z): the blade
            # points' depth is the range's times n_z / (n . m_P)
            return self.value * float(n @ ray_p) / float(n[2])
        ray_f = K_inv @ np.append(self.ref.pivot, 1.0)
        return self.given * float(n @ ray_p) / float(n @ ray_f)

    def blade_plane(self, x: np.ndarray, r: float) -> np.ndarray:
        """The fixed points' similarity (log s, theta, tx, ty) carried to the blade's depth
        (r = Z_F / Z_P: :meth:`for_pose`).

        Once the swing is de-rotated, what moves the fixed-point plane (depth Z_F) is the
        camera translation tau and the twist theta. About the principal point the
        translation is t_pp = -f tau_xy / Z and the scale s = (Z + tau_z) / Z, so for the
        blade at Z_P = Z_F / r, t_pp,P = r t_pp,F and s_P - 1 = r (s_F - 1), with the
        same theta. tau comes from the fixed points themselves, tracked to a few
        hundredths of a pixel, and not from the autopilot's position (centimetres of
        noise, the parallax being r - 1 of it): only the de-rotation residual of the
        swing, not from tau, is scaled by r with it.
        """
        d = complex(*(self.ref.pivot - self.intrinsics.pp))
        twist = complex(math.cos(x[1]), math.sin(x[1]))
        s_f = math.exp(x[0])
        s_p = 1.0 + r * (s_f - 1.0)
        t_pp = complex(x[2], x[3]) - (s_f * twist - 1.0) * d
        t_p = r * t_pp + (s_p * twist - 1.0) * d
        return np.array([math.log(s_p), x[1], t_p.real, t_p.imag])
