"""A whole record compensated offline: the telemetry fed as the live node gets it, and the depth ratio
from motion parallax and the camera mount's tilt measured over it applied from the first frame."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from bladevib_ros.core.drift.compensator import DriftCompensator
from bladevib_ros.core.drift.mount import MOUNT_TOLERANCE_DEG, MountEstimate, estimate_mount
from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TelemetrySample, TrackFrame


def compensate_record(points: PointsConfig, camera, params: DriftParams, tracks: Sequence[TrackFrame],
                      telemetry: Sequence[TelemetrySample]) -> list[DisplacementFrame]:
    """Drift compensation of every frame of a record (``telemetry`` sorted by stamp); one frame out per
    frame in, in order.

    Before each frame, the telemetry stamped up to its horizon (stamp + ``telemetry_lead_s``) is fed:
    what the lockstep player publishes before the image and what the live node waits for.

    Without ``reference_length_mm`` the depth ratio comes from the motion parallax
    (:class:`~.motion_parallax.ParallaxRatio`), known only once the hover has wandered enough for
    its gate, seconds to tens of seconds in; a causal pass compensates the frames before with 1,
    an error of (r - 1) times the fixed points' drift. The whole record is at hand here: when the
    first pass ends with a ratio (its last fit, over all the frames), the record is compensated
    again with that ratio from the first frame (:class:`~.motion_parallax.KnownRatio`).

    In ``fused`` mode the first pass also measures the camera mount's tilt (:func:`~.mount.estimate_mount`,
    the fixed points' twist against the attitude); where it is off the configured ``mount_rpy_deg`` by
    more than :data:`~.mount.MOUNT_TOLERANCE_DEG`, the record is compensated again with the measured one
    (every frame flagged ``mount_from_record``: the live graph needs it in ``mount_rpy_deg``).
    """
    first, out, angles = _one_pass(points, camera, params, tracks, telemetry, None)
    parallax = first.depth.parallax if first.depth is not None else None
    ratio = parallax.ratio if parallax is not None else None
    mount = record_mount(first, tracks, angles) if params.mode == "fused" else None
    if ratio is None and mount is None:
        return out
    again = params if mount is None else replace(params, mount_rpy_deg=mount.rpy_deg)
    out = _one_pass(points, camera, again, tracks, telemetry, ratio)[1]
    if mount is not None:
        for frame in out:
            frame.quality["mount_from_record"] = True
    return out


def record_mount(drift: DriftCompensator, tracks: Sequence[TrackFrame], angle_rad: np.ndarray) -> MountEstimate | None:
    """The mount a pass's fixed-point angles and attitude measure, if it is off the configured one by more than
    :data:`~.mount.MOUNT_TOLERANCE_DEG` (None: within it, or not measured)."""
    stamps = np.array([tr.stamp_ns for tr in tracks], np.int64)
    R_cam, ok = drift.camera_attitude(drift.lookahead.query_ns(stamps))
    R_body = np.where(ok[:, None, None], R_cam @ drift.mount.T, np.nan)
    found = estimate_mount(angle_rad, R_body, drift.params.mount_rpy_deg)
    return found if found is not None and found.off_by_deg() > MOUNT_TOLERANCE_DEG else None


def _one_pass(points: PointsConfig, camera, params: DriftParams, tracks: Sequence[TrackFrame],
              telemetry: Sequence[TelemetrySample],
              parallax_ratio: float | None) -> tuple[DriftCompensator, list[DisplacementFrame], np.ndarray]:
    """The compensator after the record, its frames, and each frame's measured fixed-point angle (NaN: none)."""
    drift = DriftCompensator(points, camera, params, parallax_ratio=parallax_ratio)
    k, out, angles = 0, [], []
    for tr in tracks:
        horizon_ns = drift.horizon_ns(tr.stamp_ns)
        while k < len(telemetry) and telemetry[k].stamp_ns <= horizon_ns:
            drift.add_telemetry(telemetry[k])
            k += 1
        if (frame := drift.update(tr)) is not None:
            out.append(frame)
        angles.append(drift.fixed.angle_rad)
    return drift, out + drift.flush(), np.array(angles)
