"""Drift-compensation settings: :class:`DriftParams`, the node's :data:`SETTINGS` and their checks."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from bladevib_ros.core.filters import HighpassParams
from bladevib_ros.core.settings import Setting, resolve
from bladevib_ros.errors import InputError

MODES = ("fixed_point", "highpass", "telemetry", "fused")
PLANE_NORMALS = ("hover", "reference")
RANGE_BEAMS = ("body", "camera")

class DriftError(InputError):
    """Invalid drift-compensation settings or inputs."""


@dataclass(frozen=True)
class DriftParams:
    mode: str = "fused"
    highpass: HighpassParams = HighpassParams()
    frame_rate_hz: float = 0.0  # for the high-pass design; 0: from the first frames' stamps
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # camera mount in body FLU (roll, pitch, yaw), before FLU->optical
    # fixed-point depth / blade depth; 1: same plane (the study's assumption); 0: measured, Z_F from the fixed
    # points' known spacing over the blade's range (DriftCompensator.depth_ratio)
    depth_ratio: float = 0.0
    # the direction depth_ratio is measured along (the planes' normal): "hover" the hover's mean view, "reference"
    # the first frame's optical axis (one sample of the wander, hence hover; docs/nodes/drift_compensator.md, Parallax)
    plane_normal: str = "hover"
    blade_range_m: float = 0.0  # nominal blade depth when no rangefinder (0: unknown)
    # where the rangefinder's beam points: "body" the vehicle's forward axis (a MAVLink DISTANCE_SENSOR of
    # orientation NONE, mavlink_bridge's range_orientation 0), "camera" the optical axis (a gimbal payload's)
    range_beam: str = "body"
    fixed_noise_px: float = 0.05  # tracker noise of a fixed point (1 sigma); for scale an upper bound (kalman.CVKalman)
    outlier_px: float = 1.0  # fixed point residual beyond which it is rejected (>= 3 fixed points)
    gate_sigma: float = 8.0  # Kalman innovation gate
    recovery_s: float = 1.0  # blend time constant after a lost measurement comes back
    recovery_gap_s: float = 0.2  # a gap at least this long counts as a loss
    telemetry_latency_s: float = 0.0  # telemetry stamps are late by this (known part)
    estimate_latency: bool = True
    max_latency_s: float = 0.25  # residual latency search range (+-)
    latency_window_s: float = 10.0  # the newest this much of fixed-point motion is correlated
    latency_min_window_s: float = 2.0  # the first estimate once this much has been seen
    latency_every_s: float = 1.0
    latency_min_corr: float = 0.9  # an estimate is applied only where the correlation peak is this high ...
    latency_agree_s: float = 0.01  # ... and within this of the estimate before it
    telemetry_timeout_s: float = 0.3  # largest telemetry gap / hold beyond the newest sample
    # telemetry used for a frame: stamped up to frame stamp + this. It must exceed the latency
    # (mavros 10-40 ms, the simulator 18 ms) + the longest sample period in use (50 ms for a
    # 20 Hz rangefinder, 20 ms for 50 Hz attitude) + stamp jitter, so that the samples on both
    # sides of the query instant are there; live, the node waits about this long for them
    # (added output latency).
    telemetry_lead_s: float = 0.1
    # attitude (body, gimbal) at the query instant from a local quadratic fit to the samples within
    # +- this (0: interpolated). The future side ends at the horizon: up to lead - latency of it.
    attitude_smoothing_s: float = 0.1
    # once SMOOTHING_HISTORY_S of attitude has come: per field, the half-width (ATTITUDE_HALF_WIDTHS_S) whose fit
    # predicts the samples best (DriftCompensator.attitude_smoothing_s_by_field); attitude_smoothing_s until then
    attitude_smoothing_auto: bool = True
    # position and range likewise (0: interpolated). They carry the drift through a fixed-point loss,
    # where their noise (and the alternation of interpolated and sampled instants at 20-30 Hz)
    # is frame-to-frame noise of the output; the UAV's translation is slow, so a wider fit costs little.
    position_smoothing_s: float = 0.25
    # scale and rotation of a frame from the filter's steps of up to this many later frames too (fixed-lag
    # Rauch-Tung-Striebel smoothing): the output comes this many frames late (3: 50 ms at 60 fps; it cuts the
    # fixed points' noise that the lever arm to the blade amplifies, docs/nodes/drift_compensator.md;
    # 0 = causal, one frame out per frame in)
    smoothing_lag_frames: int = 3

    def __post_init__(self):
        if self.mode not in MODES:
            raise DriftError(f"drift mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.plane_normal not in PLANE_NORMALS:
            raise DriftError(f"plane_normal must be one of {', '.join(PLANE_NORMALS)}, got {self.plane_normal!r}")
        if self.range_beam not in RANGE_BEAMS:
            raise DriftError(f"range_beam must be one of {', '.join(RANGE_BEAMS)}, got {self.range_beam!r}")
        if not self.depth_ratio >= 0:
            raise DriftError(f"depth_ratio must be positive (or 0: measured), got {self.depth_ratio}")
        if len(self.mount_rpy_deg) != 3:
            raise DriftError(f"mount_rpy_deg needs roll, pitch, yaw, got {list(self.mount_rpy_deg)}")
        if not self.telemetry_lead_s >= 0:
            raise DriftError(f"telemetry_lead_s must be 0 or more, got {self.telemetry_lead_s}")
        if not self.attitude_smoothing_s >= 0:
            raise DriftError(f"attitude_smoothing_s must be 0 or more, got {self.attitude_smoothing_s}")
        if not self.position_smoothing_s >= 0:
            raise DriftError(f"position_smoothing_s must be 0 or more, got {self.position_smoothing_s}")
        if not (isinstance(self.smoothing_lag_frames, int) and 0 <= self.smoothing_lag_frames <= 600):
            raise DriftError(f"smoothing_lag_frames must be a whole number in 0-600, got {self.smoothing_lag_frames!r}")


_HP = HighpassParams()
_D = DriftParams()
SETTINGS = (
    Setting("mode", _D.mode, "drift removal: " + " | ".join(MODES)),
    Setting("highpass_order", _HP.order, "elliptic high-pass order", 1, 12),
    Setting("highpass_cutoff_hz", _HP.cutoff_hz, "high-pass cut-off (Hz)", 0.01, 50.0),
    Setting("highpass_stopband_db", _HP.stopband_db, "high-pass stop-band attenuation (dB)", 10.0, 200.0),
    Setting("highpass_ripple_db", _HP.ripple_db, "high-pass pass-band ripple (dB)", 0.001, 3.0),
    Setting("frame_rate_hz", _D.frame_rate_hz, "frame rate for the high-pass; 0 = from the stamps", 0.0, 10000.0),
    Setting("mount_rpy_deg", list(_D.mount_rpy_deg), "camera mount roll, pitch, yaw (deg) in body FLU before the FLU->optical axes"),
    Setting("depth_ratio", _D.depth_ratio, "fixed-point depth / blade depth (parallax); 1 = same plane; 0 = measured "
            "from reference_length_mm and the rangefinder (or blade_range_m), without reference_length_mm "
            "from motion parallax (modes with telemetry)", 0.0, 100.0),
    Setting("plane_normal", _D.plane_normal, "direction depth_ratio is measured along: hover (mean view) | reference "
            "(first frame's optical axis)"),
    Setting("blade_range_m", _D.blade_range_m, "blade distance without a rangefinder; 0 = unknown", 0.0, 10000.0),
    Setting("range_beam", _D.range_beam, "rangefinder beam: body (the vehicle's forward axis, DISTANCE_SENSOR "
            "orientation NONE) | camera (along the optical axis, a gimbal payload's)"),
    Setting("fixed_noise_px", _D.fixed_noise_px, "fixed-point tracking noise (1 sigma px): sets the smoothing of rotation; of scale an upper bound (its own noise is learned below it)", 1e-4, 10.0),
    Setting("recovery_s", _D.recovery_s, "blend time after lost fixed points come back (s)", 0.0, 60.0),
    Setting("telemetry_latency_s", _D.telemetry_latency_s, "known telemetry latency: its stamps are late by this (s)", -5.0, 5.0),
    Setting("estimate_latency", _D.estimate_latency, "estimate the residual latency by correlating with the fixed points"),
    Setting("telemetry_lead_s", _D.telemetry_lead_s, "a frame uses the telemetry stamped up to its stamp + this (s); "
            "> latency + one attitude sample period. The bag player in lockstep publishes telemetry this far ahead", 0.0, 0.3),
    Setting("attitude_smoothing_s", _D.attitude_smoothing_s, "half-width (s) of the local quadratic fit of the attitude "
            "at a frame's instant (white attitude noise); its future side ends at telemetry_lead_s - latency; 0 = off",
            0.0, 0.5),
    Setting("attitude_smoothing_auto", _D.attitude_smoothing_auto, "choose each attitude field's half-width by "
            "leave-one-out cross-validation once 4 s of it have come (a gimbal's smooth attitude takes more smoothing "
            "than a hard-mounted camera's jitter); attitude_smoothing_s until then and with false"),
    Setting("position_smoothing_s", _D.position_smoothing_s, "half-width (s) of the local quadratic fit of position and "
            "range at a frame's instant (they bridge a fixed-point loss); 0 = off", 0.0, 1.0),
    Setting("smoothing_lag_frames", _D.smoothing_lag_frames, "scale and rotation of a frame smoothed over this many "
            "later frames too (fixed-lag RTS smoother); the output comes that many frames late; 0 = causal", 0, 600),
)


def drift_params(values: Mapping) -> DriftParams:
    """DriftParams from ``drift_compensator``'s parameters (:data:`SETTINGS`)."""
    v = resolve(SETTINGS, values)
    return DriftParams(
        mode=v["mode"], highpass=HighpassParams(v["highpass_order"], v["highpass_cutoff_hz"], v["highpass_stopband_db"],
                                                v["highpass_ripple_db"]),
        frame_rate_hz=v["frame_rate_hz"], mount_rpy_deg=tuple(float(x) for x in v["mount_rpy_deg"]),
        depth_ratio=v["depth_ratio"], plane_normal=v["plane_normal"], blade_range_m=v["blade_range_m"],
        range_beam=v["range_beam"], fixed_noise_px=v["fixed_noise_px"],
        recovery_s=v["recovery_s"], telemetry_latency_s=v["telemetry_latency_s"], estimate_latency=v["estimate_latency"],
        telemetry_lead_s=v["telemetry_lead_s"], attitude_smoothing_s=v["attitude_smoothing_s"],
        attitude_smoothing_auto=v["attitude_smoothing_auto"], position_smoothing_s=v["position_smoothing_s"],
        smoothing_lag_frames=int(v["smoothing_lag_frames"]))
