"""The offline instrument: one pass over a bag with the very core the nodes run.

``bladevib analyze`` and the demo's report call :func:`analyze_bag`. The order of
work per frame is the live graph's: telemetry up to the image stamp is handed
to the drift compensator before the image (as the bag player publishes them,
merged by time), then undistort → track → drift compensation; modal
identification runs on the whole record and in sliding windows.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bladevib_ros.core.camera import CameraModel, Rectifier
from bladevib_ros.core.drift import DriftCompensator, DriftParams
from bladevib_ros.core.framing import FrameClock
from bladevib_ros.core.metrics import agreement, match_frequencies
from bladevib_ros.core.modal import ModalParams, SlidingModalIdentifier, identify
from bladevib_ros.core.tracker import MultiPointTracker, TrackerParams
from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TelemetrySample, TrackFrame
from bladevib_ros.io.bag import BagError, SessionBag
from bladevib_ros.io.params import dataclass_from_params, load_param_file, node_params
from bladevib_ros.io.points import check_inside, load_points
from bladevib_ros.io.tables import read_table
from bladevib_ros.paths import config_dir


@dataclass
class PipelineStats:
    frames_processed: int = 0
    frames_dropped: int = 0  # missing from the stream (stamp gaps)
    frames_undecodable: int = 0
    stamps_backwards: int = 0  # backwards or duplicated stamps, refused
    telemetry_samples: int = 0
    invalid_per_point: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass
class PipelineParams:
    """Core settings, read from the graph's parameter file (same names as the nodes')."""

    tracker: TrackerParams = field(default_factory=TrackerParams)
    drift: DriftParams = field(default_factory=DriftParams)
    modal: ModalParams = field(default_factory=ModalParams)

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> PipelineParams:
        doc = load_param_file(path or config_dir() / "graph.yaml")
        return cls(dataclass_from_params(TrackerParams, node_params(doc, "tracker")),
                   dataclass_from_params(DriftParams, node_params(doc, "drift_compensator")),
                   dataclass_from_params(ModalParams, node_params(doc, "modal_identifier")))


@dataclass
class AnalysisResult:
    bag_dir: Path
    points: PointsConfig
    first_frame: np.ndarray  # rectified mono8
    tracks: list[TrackFrame]
    displacement: list[DisplacementFrame]
    modal: dict  # modal.json document
    stats: PipelineStats
    drift_mode: str
    truth: dict[str, dict[str, np.ndarray]] | None = None  # ground truth at the processed frames
    metrics: dict | None = None

    @property
    def t_s(self) -> np.ndarray:
        return np.array([d.stamp_ns for d in self.displacement]) * 1e-9

    @property
    def blade_ids(self) -> list[str]:
        return [p.id for p in self.points.blade]

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / float(np.median(np.diff(self.t_s)))

    def displacement_mm(self, point_id: str, axis: str) -> np.ndarray:
        j = self.blade_ids.index(point_id)
        vals = np.array([(d.dx_mm if axis == "x" else d.dy_mm)[j] for d in self.displacement])
        valid = np.array([d.valid[j] for d in self.displacement])
        return np.where(valid, vals, np.nan)

    def raw_px(self, point_id: str, axis: str) -> np.ndarray:
        i = self.points.index(point_id)
        return np.array([(tr.x if axis == "x" else tr.y)[i] if tr.valid[i] else np.nan for tr in self.tracks])

    def drift_px(self, axis: str) -> np.ndarray:
        return np.array([d.drift_x_px if axis == "x" else d.drift_y_px for d in self.displacement])

    def displacement_table(self) -> tuple[list[str], np.ndarray]:
        """Columns and values of displacement.csv (interfaces §2)."""
        columns, values = [], []
        for pid in self.blade_ids:
            for axis in ("x", "y"):
                columns.append(f"{pid}_d{axis}_mm")
                values.append(self.displacement_mm(pid, axis))
        return columns, np.column_stack(values)


def _telemetry(session: SessionBag) -> list[TelemetrySample]:
    """Telemetry of a session: the tlog sidecar if present, else mavros topics recorded in the bag."""
    tlog = session.path / "telemetry.tlog"
    if tlog.is_file():
        from bladevib_ros.io.tlog import read_tlog_telemetry

        return read_tlog_telemetry(tlog)
    from bladevib_ros.nodes.telemetry_msgs import TELEMETRY_TOPICS, msg_to_telemetry

    samples = [msg_to_telemetry(topic, session.deserialize(raw, conn.msgtype))
               for topic, _, raw, conn in session.messages([t for t in TELEMETRY_TOPICS if t in session.topics])]
    return sorted(samples, key=lambda s: s.stamp_ns)


def iter_tracks(session: SessionBag, points: PointsConfig, params: TrackerParams, stats: PipelineStats,
                first_frame: list | None = None) -> Iterator[TrackFrame]:
    """Undistort and track every usable frame of a bag (what ``bladevib track`` writes)."""
    info = session.camera_info()
    if info is None:
        raise BagError(f"bag {session.path} has no /camera/camera_info: cannot undistort (record it, or calibrate)")
    camera = CameraModel.from_camera_info(info)
    check_inside(points, camera.width, camera.height)
    rectifier = Rectifier(camera)
    tracker = MultiPointTracker(points, params)
    clock = FrameClock()
    for frame in session.frames():
        if clock.check(frame.stamp_ns) != "ok":
            continue
        rect = rectifier.rectify(frame.mono8)
        if first_frame is not None and not first_frame:
            first_frame.append(rect)
        yield tracker.update(rect, frame.stamp_ns)
    stats.frames_dropped = clock.dropped
    stats.stamps_backwards = clock.backwards + clock.duplicates
    stats.frames_undecodable = session.frame_stats.undecodable
    stats.notes.extend(session.frame_stats.errors[:5])
    if session.skipped_topics:
        stats.notes.append(f"skipped topics of unknown type: {', '.join(session.skipped_topics)}")


def analyze_bag(bag_dir: str | Path, points_path: str | Path | None = None, params: PipelineParams | None = None,
                progress: Callable[[int, int], None] | None = None, baseline: dict | None = None) -> AnalysisResult:
    bag_dir = Path(bag_dir)
    points = load_points(points_path or bag_dir / "points.yaml")
    params = params or PipelineParams.from_file()
    stats = PipelineStats()
    with SessionBag(bag_dir) as session:
        camera = CameraModel.from_camera_info(info) if (info := session.camera_info()) is not None else None
        if camera is None:
            raise BagError(f"bag {bag_dir} has no /camera/camera_info: cannot undistort (record it, or calibrate)")
        telemetry = _telemetry(session)
        stats.telemetry_samples = len(telemetry)
        drift = DriftCompensator(points, camera, params.drift)
        first: list = []
        tracks, disp = [], []
        k = 0
        total = sum(1 for _ in session.messages([session.image_topic])) if progress else 0
        for tr in iter_tracks(session, points, params.tracker, stats, first):
            while k < len(telemetry) and telemetry[k].stamp_ns <= tr.stamp_ns:
                drift.add_telemetry(telemetry[k])
                k += 1
            tracks.append(tr)
            disp.append(drift.update(tr))
            if progress:
                progress(len(tracks), total)
    if not disp:
        raise BagError(f"bag {bag_dir} has no decodable image")
    stats.frames_processed = len(disp)
    stats.invalid_per_point = {p.id: int(sum(not t.valid[i] for t in tracks)) for i, p in enumerate(points.points)}
    result = AnalysisResult(bag_dir, points, first[0], tracks, disp, {}, stats, params.drift.mode)
    result.modal = identify_record(result, params.modal, baseline)
    _attach_truth(result)
    return result


def identify_record(res: AnalysisResult, params: ModalParams, baseline: dict | None = None) -> dict:
    """Whole-record modes plus the sliding-window history, as the modal.json document."""
    axis = res.points.measure_axis
    t = res.t_s
    y = np.column_stack([res.displacement_mm(pid, axis) for pid in res.blade_ids])
    doc = identify(t, y, res.blade_ids, params).to_dict()
    sliding = SlidingModalIdentifier(res.blade_ids, params)
    windows = []
    for ti, row in zip(t, y):
        out = sliding.update(ti, row)
        if out is not None:
            windows.append({"t_end_s": float(ti), **out.to_dict()})
    doc["windows"] = windows
    doc["measure_axis"] = axis
    if baseline is not None:
        from bladevib_ros.io.modal_json import compare_to_baseline

        doc["baseline"] = compare_to_baseline(doc, baseline, params)
    return doc


def _attach_truth(res: AnalysisResult) -> None:
    """Ground truth and error figures for synthetic sessions (interfaces §1)."""
    gt_path = res.bag_dir / "ground_truth.csv"
    if not gt_path.is_file():
        return
    gt = read_table(gt_path)
    t = res.t_s
    idx = np.searchsorted(gt.t_s, t)
    idx = np.clip(idx, 0, len(gt.t_s) - 1)
    matched = np.abs(gt.t_s[idx] - t) < 1e-6
    truth, rows = {}, []
    for pid in res.blade_ids:
        truth[pid] = {}
        for axis in ("x", "y"):
            col = f"{pid}_d{axis}_mm"
            if col not in gt.columns:
                continue
            true = np.where(matched, gt.column(col)[idx], np.nan)
            truth[pid][axis] = true
            a = agreement(res.displacement_mm(pid, axis), true)
            rows.append({"point": pid, "axis": axis, "rmse_mm": a.rmse, "rho": a.rho, "r2": a.r2, "n": a.n,
                         "peak_measured_mm": a.peak_measured, "peak_true_mm": a.peak_true})
    res.truth = truth
    metrics: dict = {"displacement": rows}
    scene_path = res.bag_dir / "scene.yaml"
    if scene_path.is_file():
        import yaml

        scene = yaml.safe_load(scene_path.read_text()) or {}
        true_hz = sorted(float(m["frequency_hz"]) for m in scene.get("modes", []))
        found = [m["frequency_hz"] for m in res.modal.get("modes", [])]
        metrics["frequencies"] = [{"true_hz": ft, "identified_hz": fm, "relative_error": err}
                                  for ft, fm, err in match_frequencies(found, true_hz)]
    res.metrics = metrics
