"""run.json: the summary of one ``bladevib analyze`` run (interfaces §2)."""
from __future__ import annotations

import dataclasses

import numpy as np

from bladevib_ros.core.quality import noise_floor_rms


def _finite(v) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


def point_quality(res) -> dict[str, dict]:
    """Per point: tracked fraction, the tracker's mean confidence where tracked, and for blade
    points the noise of the measured displacement (mm, :func:`noise_floor_rms`; None when the
    modes leave no band to read it in)."""
    n = max(len(res.tracks), 1)
    modes = [m["frequency_hz"] for m in res.modal.get("modes", [])]
    out = {}
    for i, p in enumerate(res.points.points):
        valid = np.array([t.valid[i] for t in res.tracks], bool)
        conf = np.array([t.confidence[i] for t in res.tracks], float)[valid]
        entry = {"role": p.role, "tracked_fraction": float(valid.sum() / n),
                 "mean_confidence": _finite(conf.mean()) if conf.size else None, "noise_mm": None,
                 "axes": None}
        if not p.is_fixed:
            entry["axes"] = res.axis_status(p.id)
            observed = res.observed_axes(p.id)
            axis = res.points.measure_axis if res.points.measure_axis in observed else next(iter(observed), None)
            if axis is not None and len(res.t_s) > 1:
                entry["noise_mm"] = noise_floor_rms(res.displacement_mm(p.id, axis), res.sample_rate_hz,
                                                    max(modes) if modes else res.sample_rate_hz / 4)
        out[p.id] = entry
    return out


def telemetry_summary(res) -> dict:
    """``stats.telemetry_check`` when the run checked its telemetry against the images; else
    what is known: whether the drift stage was given telemetry at all, and why."""
    check = getattr(res.stats, "telemetry_check", None)
    if check is not None:
        return dataclasses.asdict(check) if dataclasses.is_dataclass(check) else dict(check)
    if not res.stats.telemetry_samples:
        used, reason = False, "no telemetry (no mavros topics in the bag, no telemetry.tlog beside it)"
    elif res.drift_mode not in ("telemetry", "fused"):
        used, reason = False, f"drift mode {res.drift_mode} does not use telemetry"
    else:
        used, reason = True, f"{res.stats.telemetry_samples} samples fused without a check against the images"
    return {"used": used, "reason": reason, "offset_s": None, "overlap_fraction": None, "agreement": None}


def run_summary(res) -> dict:
    s = res.stats
    return {
        "bag": str(res.bag_dir),
        "frames": {"read": s.frames_read, "used": s.frames_processed, "dropped": s.frames_dropped,
                   "bad": s.frames_undecodable + s.stamps_backwards,
                   "undecodable": s.frames_undecodable, "stamps_backwards": s.stamps_backwards},
        "topics": {"used": s.topics.used, "ignored": s.topics.ignored, "unknown_types": s.topics.unknown_types},
        "points": point_quality(res),
        "telemetry": telemetry_summary(res),
        "drift_mode": res.drift_mode,
        "warnings": res.warnings(),
    }
