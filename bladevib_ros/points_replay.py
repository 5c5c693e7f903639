"""``bladevib analyze`` of a bag whose points were changed at run time: each recorded change applied at its stamp.

The live tracker takes a change at an image and publishes it, stamped with that image, on
``/bladevib/points_applied`` (:mod:`bladevib_ros.nodes.points_topic`); the bag's changes are those
(:func:`~bladevib_ros.io.points.recorded_changes`). From that image the tracker restarts with the new
set (the points it had from where it has them, new and moved ones where they were put), the drift
compensator with the set as the change gives it. :func:`analyze_with_changes` does the same, so the
replay gives the live displacements; the record's points are the last set (changes only add or
move points), earlier frames have the points that did not exist yet as not valid.
"""
from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bladevib_ros.core.modal import ModalResult
from bladevib_ros.core.points_change import continue_from, forget_moved
from bladevib_ros.core.tracker import MultiPointTracker, TrackerParams
from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TrackFrame
from bladevib_ros.io.bag import check_bag_dir
from bladevib_ros.io.points import PointsChange, check_inside, load_points, recorded_changes
from bladevib_ros.io.rectified import DecoderWorker
from bladevib_ros.pipeline import AnalysisResult, PipelineParams, analyze_bag, compensate, result_of, track_bag


@dataclass(frozen=True)
class Stretch:
    """Frames from ``start_ns`` to the next change, tracked with one set of points."""

    start_ns: int
    tracked: PointsConfig
    """The set the tracker restarted with: unmoved points from where it had them."""
    configured: PointsConfig
    """The set as the change gives it: what the drift compensator node restarts with."""


class SwitchingTracker:
    """A :class:`MultiPointTracker` that takes each change at the first frame stamped at or after it.

    As the tracker node: the changes due at a frame are taken together (the newest set, every
    point any of them moved), a moved point restarts where it was put (its tracked position is
    forgotten), every other point it had carries on from where it is tracked
    (:func:`~bladevib_ros.core.points_change.continue_from`). ``stretches``: one :class:`Stretch`
    per set of points, the first from stamp 0.
    """

    def __init__(self, points: PointsConfig, params: TrackerParams, changes: list[PointsChange]):
        self._params, self._changes = params, sorted(changes, key=lambda c: c.from_stamp_ns)
        self._tracker = MultiPointTracker(points, params)
        self.stretches: list[Stretch] = [Stretch(0, points, points)]

    def update(self, grey: np.ndarray, stamp_ns: int) -> TrackFrame:
        due = [c for c in self._changes if c.from_stamp_ns <= stamp_ns]
        if due:
            self._changes = self._changes[len(due):]
            points = self.stretches[-1].tracked
            pos_px = forget_moved(points, self._tracker.pos, {m for c in due for m in c.moved})
            points = continue_from(points, pos_px, due[-1].points)
            check_inside(points, grey.shape[1], grey.shape[0])
            self._tracker = MultiPointTracker(points, self._params)
            self.stretches.append(Stretch(stamp_ns, points, due[-1].points))
        return self._tracker.update(grey, stamp_ns)


def analyze_with_changes(bag_dir: str | Path, points_path: str | Path | None = None,
                         params: PipelineParams | None = None, progress: Callable[[int, int], None] | None = None,
                         baseline: ModalResult | None = None, camera_topics: tuple[str | None, str | None] = (None, None),
                         decoder: DecoderWorker | None = None) -> AnalysisResult:
    """:func:`~bladevib_ros.pipeline.analyze_bag`, with the bag's recorded points changes applied
    (:func:`~bladevib_ros.io.points.recorded_changes`; none: exactly ``analyze_bag``). Each stretch
    between changes is drift-compensated on its own, as the drift compensator restarts at a change."""
    bag_dir = check_bag_dir(bag_dir)
    changes = recorded_changes(bag_dir)
    if not changes:
        return analyze_bag(bag_dir, points_path, params, progress, baseline, camera_topics, decoder)
    trackers: list[SwitchingTracker] = []

    def make_tracker(points: PointsConfig, tracker_params: TrackerParams) -> SwitchingTracker:
        trackers.append(SwitchingTracker(points, tracker_params, changes))
        return trackers[-1]

    with decoder or nullcontext():
        points = load_points(points_path or bag_dir / "points.yaml")
        params = params or PipelineParams.from_file()
        tracked = track_bag(bag_dir, points, params.tracker, progress, make_tracker, camera_topics=camera_topics,
                            decoder=decoder)
    stretches = trackers[0].stretches
    ends = [s.start_ns for s in stretches[1:]] + [None]
    displacement = []
    for stretch, end in zip(stretches, ends):
        seg_tracks = [t for t in tracked.tracks if t.stamp_ns >= stretch.start_ns and (end is None or t.stamp_ns < end)]
        if seg_tracks:
            displacement += compensate(replace(tracked, points=stretch.configured, tracks=seg_tracks), params.drift)
    final = stretches[-1].tracked
    # a point is "not tracked" in a frame it was there for, not before it was added
    tracked.stats.invalid_per_point = {p.id: int(sum(i < len(t.valid) and not t.valid[i] for t in tracked.tracks))
                                       for i, p in enumerate(final.points)}
    tracks = [_padded_tracks(t, len(final.points)) for t in tracked.tracks]
    tracked.stats.notes.append(f"{len(stretches) - 1} points change(s) recorded on /bladevib/points applied at their "
                               f"stamps; {len(final.points)} points at the end")
    blade_ids = [p.id for p in final.blade]
    return result_of(replace(tracked, points=final, tracks=tracks),
                     [_padded_displacement(d, blade_ids) for d in displacement], params, baseline)


def _padded_tracks(tr: TrackFrame, n: int) -> TrackFrame:
    """``tr`` with the points it does not have yet (appended by later changes) as NaN, not valid."""
    pad = n - len(tr.x)
    if pad == 0:
        return tr
    nan = np.full(pad, np.nan)
    normal = None if tr.edge_normal is None else np.vstack([tr.edge_normal, np.full((pad, 2), np.nan)])
    return TrackFrame(tr.stamp_ns, np.concatenate([tr.x, nan]), np.concatenate([tr.y, nan]),
                      np.concatenate([tr.scale, nan]), np.concatenate([tr.confidence, nan]),
                      np.concatenate([tr.valid, np.zeros(pad, bool)]), normal)


def _padded_displacement(d: DisplacementFrame, blade_ids: list[str]) -> DisplacementFrame:
    """``d`` over ``blade_ids`` (a superset, same order), NaN and not valid where it has no value."""
    if d.ids == blade_ids:
        return d
    index = {pid: j for j, pid in enumerate(d.ids)}

    def column(values, fill):
        return np.array([values[index[pid]] if pid in index else fill for pid in blade_ids])

    return replace(d, ids=list(blade_ids), dx_mm=column(d.dx_mm, np.nan), dy_mm=column(d.dy_mm, np.nan),
                   valid=column(d.valid, False).astype(bool))
