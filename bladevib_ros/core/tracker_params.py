"""Settings of :class:`~bladevib_ros.core.tracker.MultiPointTracker` and their ROS 2 parameters."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from bladevib_ros.core.dsst import DSSTParams
from bladevib_ros.core.reacquire import SearchParams
from bladevib_ros.core.settings import Setting, resolve


@dataclass(frozen=True)
class TrackerParams:
    """Confidence thresholds and refinement settings around :class:`DSSTParams`."""

    dsst: DSSTParams = field(default_factory=DSSTParams)
    search: SearchParams = field(default_factory=SearchParams)  # re-acquisition of a lost 2-D point
    psr_valid: float = 4.0  # below: the correlation peak is not trusted
    psr_update: float = 6.0  # below: the DSST model does not learn from this frame
    ncc_valid: float = 0.8  # Hann-weighted NCC with the first-frame reference
    ncc_update: float = 0.85
    ncc_redetect: float = 0.8  # template-matching score that ends a loss
    redetect_radius_factor: float = 1.0  # search radius when lost, in template sizes
    redetect_gate_factor: float = 0.35  # an edge point farther across the edge from its last valid deflection
    # than this (template sizes) is invalid: the blade moves a few px between frames, an occluder border ~size
    lk_scale: bool = True  # LK refines the DSST scale too (the DSST scale moves in 2 % steps)
    lk_scale_tolerance: float = 0.05  # LK's scale may differ from the point's last valid one by at most this
    # fraction (the range changes slowly; the DSST's own estimate jumps in 2 % steps, by 2-3 in the first frames)
    edge_ratio: float = 0.1  # λ_min/λ_max of the reference Hessian below which a point is an edge
    blade_edge_side: bool = True  # blade points: find an edge with one uniform side, weight that side only
    side_band_px: float = 3.0  # ... plus this band beyond the edge
    clutter_memory: bool = True  # ... measured over the clutter remembered beyond it (core.clutter)
    side_quality_valid: float = 0.95  # model correlation of such an edge below which it is not valid
    edge_length_factor: float = 1.5  # a blade point on an edge: its reference template is this many times its size
    # along the edge, where nothing is measured: more rows average noise and the pull of the clutter beyond a
    # one-sided edge. Simulator 12 s, px across, x1 / 1.5 / 2 / 3: complex_background 0.076 / 0.063 / 0.057 / 0.062,
    # illumination 0.017 / 0.014 / 0.013; end to end 1.5 beat 2 on all four scenes (hard_mounted's rho 0.9914 at 1,
    # 0.9907 at 1.5, 0.9900 at 2: a longer window sees more of its camera's roll jitter)
    lk_max_iter: int = 8  # a cap: the joint translation–scale update gains a factor ~0.1–0.15 per step, so the
    # DSST's ≤ 0.2 px start error is below 1e-3 px after 3–4 (simulator sessions)
    lk_tol_px: float = 1e-3  # last step, px (scale: at the template border); what remains is ~0.15 of it,
    # far below the 0.0016 px noise-free error (1e-4 gave the same figures to 4 digits with 30 % more samples)
    refine: bool = True  # False: DSST only (for comparison)
    psr_confident: float = 8.0  # PSR at which a DSST peak alone is confident (core.confidence: 0.5 there) ...
    psr_relative_valid: float = 0.5  # ... if not below this fraction of the point's running-mean PSR (an occluder).
    # The mean is over the valid frames, rate psr_mean_rate, and is not used in the first psr_warmup_frames
    # (the filter's first frames peak far above its later level: 121, 41, 23, 15 on OTB jogging)
    psr_mean_rate: float = 0.1
    psr_warmup_frames: int = 10
    dsst_fallback: bool = True  # a 2-D point whose reference does not match (a non-rigid or turning object)
    # is valid at the DSST's position while the DSST peak is confident; its model learns, its reference does not
    working_area_px2: float = 64.0 * 64.0  # larger points run the DSST on their window resampled to this target
    # area (fDSST's working resolution): the cost no longer grows with the box
    refine_max_area_px2: float = 128.0 * 128.0  # larger points are not refined against their reference (LK's cost
    # grows with the area, its accuracy is not needed there: a metrology point is 16-64 px)
    translation_interval_frames: int = 4  # between these frames, while every point is valid and its appearance
    # steady, the DSST translation filter is skipped: LK starts from the constant-velocity extrapolation
    # (:meth:`MultiPointTracker._track_without_filter`); 1 = the filter every frame, as published
    steady_ncc_drop: float = 0.05  # a frame without the filter: its NCC (one-sided edge: model correlation) may be
    # this much below the last filtered frame's,
    steady_photometry_change: float = 0.1  # ... and its grey level and contrast (one-sided edge: the blade side's
    # level) differ from it by this fraction; else the frame runs the filter (occlusion, flash)
    scale_interval_frames: int = 4  # run (and train) the DSST scale filter every n-th frame; 1 = as published.
    # LK refines the scale jointly every frame against the reference, so the filter only keeps the start within
    # LK's reach: every 4th frame gave the same simulator figures to 3 decimals as every frame (ideal,
    # illumination, complex_background, hard_mounted, 12 s), tracks a zoom of 0.8 %/frame as well, and costs
    # 0.81-0.88x the CPU there, decoding included (0.4x on 7 textured points, where the scale filter's fHOG dominates)


SETTINGS = (
    Setting("estimate_scale", True, "run the DSST scale filter (33 scales)"),
    Setting("scale_interval_frames", TrackerParams.scale_interval_frames,
            "run the scale filter every n-th frame (1 = every frame, as published; "
            "larger saves CPU when the distance changes slowly)", 1, 100),
    Setting("translation_interval_frames", TrackerParams.translation_interval_frames,
            "run the DSST translation filter every n-th frame while all points are valid and steady, LK alone "
            "between (1 = every frame, as published)", 1, 100),
    Setting("edge_length_factor", TrackerParams.edge_length_factor,
            "a blade point on an edge: its reference template is this many times its size along the edge (1 = its size)",
            1.0, 4.0),
    Setting("psr_valid", TrackerParams.psr_valid, "PSR below which a point is not valid", 0.0, 100.0),
    Setting("ncc_valid", TrackerParams.ncc_valid, "NCC with the first-frame template below which a point is not valid",
            0.0, 1.0),
)


def tracker_params(values: Mapping) -> TrackerParams:
    """TrackerParams from ``tracker``'s parameters (:data:`SETTINGS`)."""
    v = resolve(SETTINGS, values)
    return TrackerParams(dsst=DSSTParams(estimate_scale=v["estimate_scale"]), psr_valid=v["psr_valid"],
                         ncc_valid=v["ncc_valid"], scale_interval_frames=v["scale_interval_frames"],
                         translation_interval_frames=v["translation_interval_frames"],
                         edge_length_factor=v["edge_length_factor"])
