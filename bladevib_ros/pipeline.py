"""The offline instrument: one pass over a bag with the very core the nodes run.

``bladevib analyze`` and the demo's report call :func:`analyze_bag`. The order of
work per frame is the live graph's: telemetry up to the image stamp + the drift
stage's ``telemetry_lead_s`` is handed to the drift compensator before the image
(as the lockstep bag player publishes them), then undistort → track → drift compensation; modal
identification runs on the whole record and in sliding windows.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from bladevib_ros.core.camera import CameraModel, Rectifier
from bladevib_ros.core.drift import DriftParams, drift_params
from bladevib_ros.core.drift.mount import MOUNT_TOLERANCE_DEG
from bladevib_ros.core.drift.record import compensate_record
from bladevib_ros.core.framing import FrameClock
from bladevib_ros.core.metrics import agreement, match_frequencies, match_stamps
from bladevib_ros.core.ssi import mac
from bladevib_ros.core.modal import ModalResult, ModalSettings, identify_record, modal_settings
from bladevib_ros.core.quality import DRIFT_CORRELATION_LIMIT, drift_correlation
from bladevib_ros.core.telemetry_check import CheckParams, TelemetryCheck, check_telemetry
from bladevib_ros.core.tracker import MultiPointTracker, TrackerParams, tracker_params
from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TelemetrySample, TrackFrame
from bladevib_ros.errors import InputError
from bladevib_ros.io.bag import BagError, FrameStats, SessionBag, TopicUse, check_bag_dir, stamp_to_ns
from bladevib_ros.io.params import load_param_file, node_params
from bladevib_ros.io.points import check_inside, load_points
from bladevib_ros.io.rectified import DecoderWorker, as_mono8, bag_frames
from bladevib_ros.io.tables import TableError, read_table
from bladevib_ros.paths import config_dir


@dataclass
class PipelineStats:
    frames_read: int = 0  # image messages of the chosen topic in the bag
    frames_processed: int = 0
    frames_dropped: int = 0  # missing from the stream (stamp gaps)
    frames_undecodable: int = 0
    stamps_backwards: int = 0  # backwards or duplicated stamps, refused
    telemetry_samples: int = 0
    invalid_per_point: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    telemetry_check: TelemetryCheck | None = None  # what compensate() decided about the telemetry
    topics: TopicUse = field(default_factory=TopicUse)


@dataclass
class PipelineParams:
    """Core settings, read from the graph's parameter file (same names as the nodes')."""

    tracker: TrackerParams = field(default_factory=TrackerParams)
    drift: DriftParams = field(default_factory=DriftParams)
    modal: ModalSettings = field(default_factory=lambda: modal_settings({}))

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> PipelineParams:
        doc = load_param_file(path or config_dir() / "graph.yaml")
        return cls(tracker_params(node_params(doc, "tracker")),
                   drift_params(node_params(doc, "drift_compensator")),
                   modal_settings(node_params(doc, "modal_identifier")))


MEASURED = "measured"  # an axis of a blade point whose displacement is output
ALONG_EDGE = "not observable (along an edge)"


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

    def observed_axes(self, point_id: str) -> tuple[str, ...]:
        """Image axes along which a blade point's displacement is measured (:meth:`axis_status`)."""
        return tuple(a for a, why in self.axis_status(point_id).items() if why == MEASURED)

    def axis_status(self, point_id: str) -> dict[str, str]:
        """Per image axis of a blade point: :data:`MEASURED`, or why it is left empty.

        Both axes for a point tracked in 2-D. An edge point is measured across its
        edge only (the aperture problem): its displacement is read as (n·d)/(n·e) along
        the image axis e nearer the edge normal n (:func:`~bladevib_ros.core.drift.edges.across_edges`),
        the measurement; the other axis is left empty (0 in the model, not a measurement).
        A component that follows the drone's drift (:func:`drift_correlation`)
        is the background's motion, not the blade's.
        """
        normal = self._edge_normals.get(point_id)
        axes = ("x", "y") if normal is None else (("x",) if abs(normal[0]) >= abs(normal[1]) else ("y",))
        out = {a: MEASURED if a in axes else ALONG_EDGE for a in ("x", "y")}
        for a in axes:
            r = self._drift_correlation.get((point_id, a))
            if r is not None and r >= DRIFT_CORRELATION_LIMIT:
                out[a] = f"follows the drone's drift (|r| = {r:.2f} with the fixed points' motion): not the blade's"
        return out

    @cached_property
    def _drift_correlation(self) -> dict[tuple[str, str], float | None]:
        drift = np.array([[d.drift_x_px, d.drift_y_px] for d in self.displacement], float).reshape(-1, 2)
        out = {}
        for j, pid in enumerate(self.blade_ids):
            valid = np.array([d.valid[j] for d in self.displacement], bool)
            for a in ("x", "y"):
                vals = np.array([(d.dx_mm if a == "x" else d.dy_mm)[j] for d in self.displacement], float)
                out[pid, a] = drift_correlation(np.where(valid, vals, np.nan), drift)
        return out

    @cached_property
    def _edge_normals(self) -> dict[str, np.ndarray]:
        """Edge normal of each blade edge point (from the first track frame that has one)."""
        out: dict[str, np.ndarray] = {}
        for tr in self.tracks:
            if tr.edge_normal is None:
                continue
            for pid in self.blade_ids:
                n = tr.edge_normal[self.points.index(pid)]
                if pid not in out and np.isfinite(n).all():
                    out[pid] = n
        return out

    def warnings(self) -> list[str]:
        """One line each: what was dropped, left out or flagged in this run (run.json, the report)."""
        s = self.stats
        out = [f"point {pid}: not tracked in {n} of {s.frames_processed} frames" for pid, n in s.invalid_per_point.items() if n]
        out += [f"point {e['channel']}: left out of the modal identification (missing in "
                f"{100 * e['missing_fraction']:.0f} % of the record); no mode shape value"
                for e in self.modal.get("excluded_channels", [])]
        out += [f"point {pid} {a}: left empty: {why}" for pid in self.blade_ids
                for a, why in self.axis_status(pid).items() if why.startswith("follows")]
        return out + list(s.notes)

    def displacement_mm(self, point_id: str, axis: str) -> np.ndarray:
        """A blade point's displacement along ``axis`` (NaN where not tracked, and everywhere
        along an axis it is not observed on, :meth:`observed_axes`)."""
        j = self.blade_ids.index(point_id)
        if axis not in self.observed_axes(point_id):
            return np.full(len(self.displacement), np.nan)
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
    """Telemetry of a session exactly as the live drift_compensator receives it from the bag player.

    Mavros topics recorded in the bag win over a ``telemetry.tlog`` sidecar (as
    in the player); tlog samples are split as the player publishes them
    (:func:`_as_published`).
    """
    tlog = session.path / "telemetry.tlog"
    if any(t.startswith(MAVROS_PREFIX) for t in session.topics):
        from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES, msg_to_telemetry

        in_bag = [t for t in TOPIC_TYPES if t in session.topics]
        if in_bag:
            return sorted((msg_to_telemetry(t, session.deserialize(raw, conn.msgtype))
                           for t, _, raw, conn in session.messages(in_bag)), key=lambda s: s.stamp_ns)
    if tlog.is_file():
        from bladevib_ros.io.tlog import read_tlog_telemetry

        return sorted(_as_published(read_tlog_telemetry(tlog)), key=lambda s: s.stamp_ns)
    return []


MAVROS_PREFIX = "/mavros/"  # the telemetry topics' namespace (nodes.telemetry_msgs)


def _as_published(samples: Iterable[TelemetrySample]) -> Iterator[TelemetrySample]:
    """Each sample as the mavros messages the bag player makes of it carry it: one sample per field that is
    set, in the order pose, imu, gimbal, range, with the range rounded to float32 (``sensor_msgs/Range``)."""
    for s in samples:
        if s.position_m is not None:
            yield TelemetrySample(s.stamp_ns, position_m=tuple(float(v) for v in s.position_m))
        if s.orientation is not None:
            yield TelemetrySample(s.stamp_ns, orientation=tuple(float(c) for c in s.orientation))
        if s.gimbal_orientation is not None:
            yield TelemetrySample(s.stamp_ns, gimbal_orientation=tuple(float(c) for c in s.gimbal_orientation),
                                  gimbal_frame=s.gimbal_frame or "base_link")
        if s.range_m is not None:
            yield TelemetrySample(s.stamp_ns, range_m=float(np.float32(s.range_m)))


def track_frames(frames: Iterable[tuple[int, np.ndarray]], points: PointsConfig, params: TrackerParams,
                 stats: PipelineStats, first_frame: list | None = None,
                 make_tracker: Callable[[PointsConfig, TrackerParams], object] = MultiPointTracker) -> Iterator[TrackFrame]:
    """Track (stamp_ns, grey) frames; backwards or repeated stamps are refused and counted, as in the node.

    ``make_tracker(points, params)`` builds the tracker: any object with
    ``update(grey, stamp_ns) -> TrackFrame`` (the benchmark passes baselines), grey mono8 or uint16.
    """
    tracker = None
    clock = FrameClock()
    for stamp_ns, grey in frames:
        if clock.check(stamp_ns) != "ok":
            continue
        if tracker is None:
            check_inside(points, grey.shape[1], grey.shape[0])
            tracker = make_tracker(points, params)
            if first_frame is not None:
                first_frame.append(as_mono8(grey))  # for the report's images; the tracker takes 16 bits
        yield tracker.update(grey, stamp_ns)
    stats.frames_dropped = clock.dropped
    stats.stamps_backwards = clock.backwards + clock.duplicates


@dataclass
class TrackedSession:
    """What undistortion and tracking made of a bag: the input of drift compensation."""

    bag_dir: Path
    points: PointsConfig
    camera: CameraModel
    first_frame: np.ndarray
    tracks: list[TrackFrame]
    telemetry: list[TelemetrySample]
    stats: PipelineStats


def _used_topics(session: SessionBag) -> set[str]:
    """The topics a run reads: the camera's image and camera_info, mavros telemetry (:func:`_telemetry`)."""
    used = {session.image_topic, session.camera_info_topic}
    if any(t.startswith(MAVROS_PREFIX) for t in session.topics):
        from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES

        used |= {t for t in TOPIC_TYPES if t in session.topics}
    return used


def track_bag(bag_dir: str | Path, points: PointsConfig, params: TrackerParams,
              progress: Callable[[int, int], None] | None = None,
              make_tracker: Callable[[PointsConfig, TrackerParams], object] = MultiPointTracker,
              decoder_process: bool = True, camera_topics: tuple[str | None, str | None] = (None, None),
              decoder: DecoderWorker | None = None) -> TrackedSession:
    """Undistort and track every usable frame of a bag (what ``bladevib track`` writes); see :func:`track_frames`.

    ``decoder_process``: decode and rectify in a worker process
    (:class:`~bladevib_ros.io.rectified.DecoderWorker`), overlapped with tracking; the result is the
    same either way. ``decoder``: that worker, started by the caller for this bag and these topics
    (before its own start-up), closed here; None: started here, first thing. ``camera_topics``: (image
    topic, camera_info topic), None for the bag's one camera (:class:`~bladevib_ros.io.bag.SessionBag`).
    """
    bag_dir = Path(bag_dir)
    if decoder is None and decoder_process:
        decoder = DecoderWorker(bag_dir, camera=camera_topics)
    with decoder or nullcontext():
        return _track_session(bag_dir, points, params, progress, make_tracker, decoder, camera_topics)


def _track_session(bag_dir: Path, points: PointsConfig, params: TrackerParams,
                   progress: Callable[[int, int], None] | None,
                   make_tracker: Callable[[PointsConfig, TrackerParams], object],
                   decoder: DecoderWorker | None, camera_topics: tuple[str | None, str | None]) -> TrackedSession:
    """:func:`track_bag` with its frames from ``decoder`` (None: decoded here)."""
    stats = PipelineStats()
    with SessionBag(bag_dir, *camera_topics) as session:
        session.require_image_topic()
        stats.topics = session.topic_use(_used_topics(session))
        image_topic = session.image_topic
        frame_stats = FrameStats() if decoder else session.frame_stats  # filled as the frames are read
        telemetry = _telemetry(session)
        frames = decoder.frames(frame_stats) if decoder else bag_frames(session, mono16=True)
        total = session.message_counts.get(session.image_topic, 0)
        if progress and not total:
            total = sum(1 for _ in session.messages([session.image_topic]))
        first: list = []
        tracks = []
        for tr in track_frames(frames, points, params, stats, first, make_tracker):
            tracks.append(tr)
            if progress:
                progress(len(tracks), total)
        camera = CameraModel.from_camera_info(session.camera_info())
        stats.frames_undecodable = frame_stats.undecodable
        stats.notes.extend(frame_stats.errors[:5])
        stats.frames_read = frame_stats.decoded + frame_stats.undecodable
        others = [t for t in session.image_topics if t != session.image_topic]
        if others:
            stats.notes.append(f"other image topics ignored: {', '.join(others)} (choose with --image-topic)")
    if not tracks:
        why = f": {frame_stats.errors[0]}" if frame_stats.errors else ""
        raise BagError(f"bag {bag_dir} has no decodable image on {image_topic}{why}")
    stats.telemetry_samples = len(telemetry)
    stats.frames_processed = len(tracks)
    stats.invalid_per_point = {p.id: int(sum(not t.valid[i] for t in tracks)) for i, p in enumerate(points.points)}
    return TrackedSession(bag_dir, points, camera, first[0], tracks, telemetry, stats)


def compensate(session: TrackedSession, params: DriftParams,
               check: CheckParams | None = CheckParams()) -> list[DisplacementFrame]:
    """Drift compensation of every frame (:func:`~bladevib_ros.core.drift.record.compensate_record`: the
    telemetry up to each frame's stamp + ``params.telemetry_lead_s`` fed first, as the lockstep player
    publishes it; a depth ratio from motion parallax applied from the first frame). One frame out per
    frame in, in order.

    The telemetry is checked against the images first (:func:`~bladevib_ros.core.telemetry_check.check_telemetry`,
    ``check`` None: fed as it is): refused, the drift is compensated from the images alone (``telemetry``
    mode falls back to ``fixed_point``, or ``highpass`` without fixed points); a clock offset beyond the
    compensator's own latency search is corrected. The decision goes to ``session.stats.telemetry_check``,
    its warning to the notes, as is a camera mount measured over the record (frames flagged
    ``mount_from_record``): the live graph does not measure it, it needs it in ``mount_rpy_deg``.
    """
    telemetry = session.telemetry
    if check is not None:
        decision = check_telemetry(session.tracks, telemetry, session.points, session.camera, params, check)
        telemetry = decision.apply(telemetry)
        if not decision.used and params.mode == "telemetry":
            params = replace(params, mode="fixed_point" if session.points.fixed else "highpass")
        if session.stats is not None:
            session.stats.telemetry_check = decision
            if decision.warning:
                session.stats.notes.append(decision.warning)
    out = compensate_record(session.points, session.camera, params, session.tracks, telemetry)
    if session.stats is not None and any(d.quality.get("mount_from_record") for d in out):
        session.stats.notes.append(
            f"camera mount measured from the record, off the configured mount_rpy_deg {list(params.mount_rpy_deg)} "
            f"by more than {MOUNT_TOLERANCE_DEG:g} deg: compensated with the measured one; set drift_compensator's "
            "mount_rpy_deg (config/graph.yaml) for the live graph, which uses the configured mount")
    return out


def analyze_bag(bag_dir: str | Path, points_path: str | Path | None = None, params: PipelineParams | None = None,
                progress: Callable[[int, int], None] | None = None, baseline: ModalResult | None = None,
                camera_topics: tuple[str | None, str | None] = (None, None),
                decoder: DecoderWorker | None = None, decoder_process: bool = True) -> AnalysisResult:
    """``bladevib analyze``'s whole pass; ``decoder``, ``decoder_process``: see :func:`track_bag`
    (``decoder`` is closed here in any case)."""
    with decoder or nullcontext():
        bag_dir = check_bag_dir(bag_dir)  # before the points: their default place is the bag
        points = load_points(points_path or bag_dir / "points.yaml")
        params = params or PipelineParams.from_file()
        tracked = track_bag(bag_dir, points, params.tracker, progress, decoder_process=decoder_process,
                            camera_topics=camera_topics, decoder=decoder)
    return result_of(tracked, compensate(tracked, params.drift), params, baseline)


def result_of(tracked: TrackedSession, displacement: list[DisplacementFrame], params: PipelineParams,
              baseline: ModalResult | None = None) -> AnalysisResult:
    """Whole-record modes, truth and error figures for compensated displacement."""
    result = AnalysisResult(tracked.bag_dir, tracked.points, tracked.first_frame, tracked.tracks, displacement, {},
                            tracked.stats, params.drift.mode)
    result.modal = identify_modes(result, params.modal, baseline)
    _attach_truth(result)
    return result


def identify_modes(res: AnalysisResult, settings: ModalSettings, baseline: ModalResult | None = None) -> dict:
    """Whole-record modes along the measure axis with the sliding-window history, as modal.json.

    A record the identification cannot use (too short, no channel left) keeps
    its displacement: no modes, and the reason among the run's notes.
    """
    axis = res.points.measure_axis
    y = np.column_stack([res.displacement_mm(pid, axis) for pid in res.blade_ids])
    try:
        ident = identify_record(res.t_s, y, res.blade_ids, settings.params, settings.window_s, settings.hop_s, baseline)
    except InputError as exc:
        res.stats.notes.append(f"no modal identification: {exc}")
        return {"modes": [], "measure_axis": axis, "error": str(exc)}
    if ident.n_failed_windows:
        res.stats.notes.append(f"{ident.n_failed_windows} modal windows not analysed: {'; '.join(ident.window_errors)}")
    return {**ident.result.to_dict(), "measure_axis": axis}


def _attach_truth(res: AnalysisResult) -> None:
    """Ground truth and error figures for synthetic sessions (interfaces §1)."""
    gt_path = res.bag_dir / "ground_truth.csv"
    if not gt_path.is_file():
        return
    try:
        gt = read_table(gt_path)
    except TableError as exc:  # the truth only grades the result: an unreadable one must not cost the analysis
        res.stats.notes.append(f"no error figures: {exc}")
        return
    idx, matched = match_stamps(gt.t_s, res.t_s)
    truth, rows = {}, []
    for pid in res.blade_ids:
        truth[pid] = {}
        for axis in ("x", "y"):
            col = f"{pid}_d{axis}_mm"
            if col not in gt.columns or axis not in res.observed_axes(pid):
                continue
            true = np.full(len(idx), np.nan)
            true[matched] = gt.column(col)[idx[matched]]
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
        metrics["frequencies"] = _modes_against_truth(res.modal.get("modes", []),
                                                      scene.get("modes") or (scene.get("truth") or {}).get("modes", []))
    res.metrics = metrics


def _modes_against_truth(found: list[dict], true_modes: list[dict]) -> list[dict]:
    """Each true mode with the identified one nearest in frequency (within 10 %): frequency and damping errors."""
    true_modes = sorted(true_modes, key=lambda m: float(m["frequency_hz"]))
    rows = []
    for tm, (ft, fm, err) in zip(true_modes, match_frequencies([m["frequency_hz"] for m in found],
                                                                  [float(m["frequency_hz"]) for m in true_modes])):
        zeta_true = float(tm["damping_ratio"]) if tm.get("damping_ratio") is not None else None
        match = next((m for m in found if m["frequency_hz"] == fm), None) if fm is not None else None
        zeta = match["damping_ratio"] if match is not None else None
        rows.append({"true_hz": ft, "identified_hz": fm, "relative_error": err,
                     "true_damping": zeta_true, "identified_damping": zeta,
                     "damping_relative_error": abs(zeta - zeta_true) / zeta_true
                     if zeta is not None and zeta_true and np.isfinite(zeta) else None,
                     "mac": _shape_mac(match.get("shape"), tm.get("shape")) if match is not None else None})
    return rows


def _shape_mac(found: dict | None, true: dict | None) -> float | None:
    """MAC of an identified and a true mode shape over the points both have (None below two points)."""
    common = [p for p in (found or {}) if p in (true or {}) and found[p] is not None and np.isfinite(found[p])]
    if len(common) < 2:
        return None
    return float(mac(np.array([found[p] for p in common], float), np.array([float(true[p]) for p in common])))


def result_from_recording(bag_dir: str | Path, recording: str | Path, params: PipelineParams) -> AnalysisResult:
    """An AnalysisResult from what the live graph recorded (``tracks``, ``displacement``, ``drift``).

    The whole-record identification, truth and report then run exactly as for
    :func:`analyze_bag`, so the live graph and the offline path are compared
    on equal terms.
    """
    from bladevib_ros.nodes.messages import msg_to_displacement, msg_to_tracks  # message layouts only

    bag_dir = Path(bag_dir)
    points = load_points(bag_dir / "points.yaml")
    with SessionBag(bag_dir) as source:
        info = source.camera_info()
        if info is None:
            raise BagError(f"bag {bag_dir} has no /camera/camera_info")
        n_images = sum(1 for _ in source.messages([source.image_topic]))
        n_telemetry = len(_telemetry(source))
        topics = source.topic_use(_used_topics(source))
        first = Rectifier(CameraModel.from_camera_info(info)).rectify(next(source.frames()).mono8)
    tracks: dict[int, TrackFrame] = {}
    disp: dict[int, DisplacementFrame] = {}
    drift: dict[int, tuple[float, float, float]] = {}
    with SessionBag(recording) as rec:
        for topic, _, raw, conn in rec.messages(["/tracks", "/displacement", "/drift"]):
            msg = rec.deserialize(raw, conn.msgtype)
            if topic == "/tracks":
                tr = msg_to_tracks(msg)
                tracks[tr.stamp_ns] = tr
            elif topic == "/displacement":
                d = msg_to_displacement(msg, points.ids)
                disp[d.stamp_ns] = d
            else:
                drift[stamp_to_ns(msg.header.stamp)] = (msg.vector.x, msg.vector.y, msg.vector.z)
    stamps = sorted(set(disp) & set(tracks))
    if not stamps:
        raise BagError(f"the live recording {recording} holds no displacement")
    for s in stamps:
        if s in drift:
            disp[s].drift_x_px, disp[s].drift_y_px, disp[s].mm_per_px = drift[s]
    stats = PipelineStats(frames_read=n_images, frames_processed=len(stamps), telemetry_samples=n_telemetry, topics=topics)
    clock = FrameClock()
    for s in stamps:
        clock.check(s)
    stats.frames_dropped = clock.dropped
    if n_images > len(stamps):
        stats.notes.append(f"{n_images - len(stamps)} of the bag's {n_images} images produced no displacement in the live graph")
    result = AnalysisResult(bag_dir, points, first, [tracks[s] for s in stamps], [disp[s] for s in stamps], {},
                            stats, params.drift.mode)
    stats.invalid_per_point = {p.id: int(sum(not t.valid[i] for t in result.tracks)) for i, p in enumerate(points.points)}
    result.modal = identify_modes(result, params.modal)
    _attach_truth(result)
    return result
