"""A whole record compensated offline: the telemetry fed as the live node gets it, and the depth ratio
from motion parallax applied from the first frame."""
from __future__ import annotations

from collections.abc import Sequence

from bladevib_ros.core.drift.compensator import DriftCompensator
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
    """
    first, out = _one_pass(points, camera, params, tracks, telemetry, None)
    parallax = first.depth.parallax if first.depth is not None else None
    if parallax is None or parallax.ratio is None:
        return out
    return _one_pass(points, camera, params, tracks, telemetry, parallax.ratio)[1]


def _one_pass(points: PointsConfig, camera, params: DriftParams, tracks: Sequence[TrackFrame],
              telemetry: Sequence[TelemetrySample],
              parallax_ratio: float | None) -> tuple[DriftCompensator, list[DisplacementFrame]]:
    drift = DriftCompensator(points, camera, params, parallax_ratio=parallax_ratio)
    k, out = 0, []
    for tr in tracks:
        horizon_ns = drift.horizon_ns(tr.stamp_ns)
        while k < len(telemetry) and telemetry[k].stamp_ns <= horizon_ns:
            drift.add_telemetry(telemetry[k])
            k += 1
        if (frame := drift.update(tr)) is not None:
            out.append(frame)
    return drift, out + drift.flush()
