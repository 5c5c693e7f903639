"""``drift_compensator``: blade-point tracks + telemetry -> displacement in millimetres.

Subscribes (sensor-data QoS) ``tracks``, ``camera/camera_info`` (its P is the rectified
camera matrix) and mavros telemetry (:mod:`bladevib_ros.nodes.telemetry_msgs`): ``/mavros/imu/data``,
``/mavros/local_position/pose``, ``/mavros/mount_control/orientation``, ``/mavros/rangefinder/rangefinder``.
Publishes (reliable, the tracks' header) ``displacement`` (PointCloud2: ``id`` u4, ``dx_mm``
``dy_mm`` f8, ``valid`` u1 per blade point) and ``drift`` (Vector3Stamped: image drift at
the blade points ``x``, ``y`` in px, scale factor ``z`` in mm/px). Parameters, look-ahead,
faults and diagnostics: :class:`DriftCompensatorNode`, ``docs/nodes/drift_compensator.md``.
"""
from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import CameraInfo, PointCloud2

from bladevib_ros.core.camera import CameraModel
from bladevib_ros.core.drift import SETTINGS, DriftCompensator, DriftError, drift_params
from bladevib_ros.core.filters import FilterError
from bladevib_ros.core.telemetry_gate import DueCheck, TelemetryGate
from bladevib_ros.core.types import TrackFrame
from bladevib_ros.errors import InputError
from bladevib_ros.io.points import load_points
from bladevib_ros.nodes.common import (PUBLISHER_DEPTH, SENSOR_QOS, Diagnostics, LeanNode, declare, declare_settings,
                                       take_delivered)
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.inbox import Inbox, LocalPublisher
from bladevib_ros.nodes.messages import ChangedOnly, displacement_to_msg, msg_to_tracks, stamp_ns_of
from bladevib_ros.nodes.points_topic import PointsUpdates
from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES, msg_to_telemetry

RESTART_JUMP_NS = 1_000_000_000  # a stamp this far back is a replay loop, not a late frame
TRACKS_QUEUE = 120  # tracks messages (2 s at 60 fps) the node may fall behind before it drops the oldest
_STEADY = Clock(clock_type=ClockType.STEADY_TIME)  # the wait for telemetry is wall time, also with use_sim_time


class DriftCompensatorNode(LeanNode):
    """Converts messages, runs :class:`DriftCompensator`, publishes displacement and drift.

    Parameters: ``points_file`` (required), ``mode`` (fixed_point | highpass | telemetry |
    fused), the high-pass design, ``mount_rpy_deg``, ``depth_ratio``, ``plane_normal``,
    ``blade_range_m``, ``range_beam``, ``fixed_noise_px`` (smoothing of scale and rotation),
    ``recovery_s``, telemetry latency. Tracks that arrive before camera_info are kept (up to
    ``max_pending``) and processed when it comes.

    Telemetry look-ahead: a frame is compensated with the telemetry stamped up to its stamp +
    ``telemetry_lead_s`` (:meth:`DriftCompensator.update` ignores later samples, so the result
    does not depend on arrival timing). Frames are held, in order, until every telemetry field
    that is streaming (its newest sample within ``telemetry_timeout_s`` of the newest of any
    field) has a sample stamped at or past the frame's horizon, or until they have waited
    ``telemetry_wait_s`` (``telemetry_wait_timeouts``). No wait in ``fixed_point`` / ``highpass``
    mode, with ``telemetry_lead_s`` 0, before any telemetry, or when the newest telemetry is
    more than ``telemetry_timeout_s`` older than the frame (link down). In a lockstep replay the
    bag player publishes telemetry up to the same lead, so frames are released at once and the
    output equals ``bladevib analyze``'s. Held frames are compensated with what there is when
    the node closes.

    Faults (counted, on /diagnostics, the node keeps running): undecodable tracks or
    telemetry, a point count that does not match points.yaml, stamps going backwards (a jump
    back of more than 1 s, a replay loop, restarts the compensator), a camera_info that
    changes P (restart), a telemetry check that raises (``telemetry_check_errors``). The telemetry check
    (:class:`~bladevib_ros.core.telemetry_gate.TelemetryGate`) runs in a worker thread; its decision is
    taken at the next frame or sample. Diagnostics values: ``mode``, ``frames``, ``q_<flag>`` per frame
    quality flag, ``fixed_points_lost``, ``telemetry_latency_ms``, ``latency_corr``,
    ``depth_ratio`` (in use), ``smoothing_s_<field>`` (``attitude_smoothing_auto``),
    ``telemetry_age_ms`` (frame stamp - newest telemetry stamp), ``held``,
    ``telemetry_wait_ms``, ``telemetry_wait_timeouts``, ``points_late`` (points changes that came after the
    tracks of the image the tracker took them at: should stay 0).

    Points changed at run time: a change on ``/bladevib/points_applied`` restarts the compensator at the
    image the tracker took it at (:mod:`~bladevib_ros.nodes.points_topic`), as ``bladevib analyze`` does.
    """

    def __init__(self, **kwargs):
        super().__init__("drift_compensator", **kwargs)
        points_file = declare(self, "points_file", "", "points.yaml with the monitoring points")
        values = declare_settings(self, SETTINGS)
        self.max_pending = declare(self, "max_pending", 600, "tracks kept while waiting for camera_info",
                                   min_value=0, max_value=100000)
        self.telemetry_wait_s = declare(self, "telemetry_wait_s", 0.3, "longest a frame waits for the telemetry up to its "
                                        "stamp + telemetry_lead_s (then it is compensated with what there is)",
                                        min_value=0.0, max_value=10.0)
        self.lag_flush_s = declare(self, "lag_flush_s", 0.5, "frames held back for smoothing_lag_frames are output "
                                   "after this long without new tracks (the stream stopped)", min_value=0.001, max_value=60.0)
        if not points_file:
            raise InputError("drift_compensator: parameter points_file is required")
        self.points = load_points(points_file)  # a bad file at start-up is a configuration error
        self.params = drift_params(values)
        self.blade_index = [i for i, p in enumerate(self.points.points) if not p.is_fixed]
        self.diag = Diagnostics(self)
        self.diag.set("mode", self.params.mode)
        self._gate = TelemetryGate(self.points, self.params)  # the offline telemetry check, live (telemetry_check)
        # a check takes tenths of a second: it runs in a thread of its own, not in the frames' callback
        self._checker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="telemetry_check")
        self._running: tuple[TelemetryGate, DueCheck, Future] | None = None
        self._camera: CameraModel | None = None
        self._comp: DriftCompensator | None = None
        self._pending: deque = deque()
        self._held: deque[tuple[PointCloud2, TrackFrame, int]] = deque()  # (msg, tracks, arrival ns), waiting for telemetry
        self._headers: deque = deque()  # of the frames the compensator holds back (smoothing_lag_frames)
        self._pending_telemetry: deque = deque(maxlen=10000)
        self._telemetry_since_tracks: deque = deque(maxlen=10000)
        self._newest_telemetry_ns: int | None = None
        self._pub = LocalPublisher(self, PointCloud2, "displacement", PUBLISHER_DEPTH)
        self._drift_pub = self.create_publisher(Vector3Stamped, "drift", PUBLISHER_DEPTH)
        # tracks are small: a deep queue rides out the modal window or a slow frame of a node sharing the
        # executor; what still overflows it is counted, not lost inside the middleware
        self._inbox = Inbox(self, PointCloud2, "tracks", self._on_tracks, self._on_behind, depth=TRACKS_QUEUE)
        self.create_subscription(CameraInfo, "camera/camera_info", ChangedOnly(CameraInfo, self._on_camera_info),
                                 SENSOR_QOS, raw=True)
        # wakes up for the telemetry_wait_s of the oldest held frame; idle (cancelled) while none is held
        self._wait_timer = self.create_timer(max(self.telemetry_wait_s, 1e-3), self._release, clock=_STEADY)
        self._wait_timer.cancel()
        self._flush_timer = self.create_timer(self.lag_flush_s, self._flush, clock=_STEADY)
        self._flush_timer.cancel()
        self._telemetry_subs = {
            topic: self.create_subscription(msg_type, topic, lambda m, t=topic: self._on_telemetry(t, m), SENSOR_QOS)
            for topic, msg_type in TOPIC_TYPES.items()}
        self._updates = PointsUpdates(self, lambda text: self.diag.problem("WARN", text, "rejected_points"))
        self.diag.state("OK", "waiting for camera/camera_info")

    # ---- inputs ----
    def _on_camera_info(self, msg: CameraInfo) -> bool:
        """A camera_info that differs from the last one accepted (:class:`ChangedOnly`); False if refused."""
        try:
            camera = CameraModel.from_camera_info(msg)
        except InputError as exc:
            self.diag.problem("WARN", f"camera_info ignored: {exc}", "bad_camera_info")
            return False
        if self._camera is not None and np.array_equal(camera.P, self._camera.P):
            return True
        if self._camera is not None:
            self.diag.problem("WARN", "camera_info changed P: drift compensation restarts", "restarts")
            self._flush()
        self._camera = camera
        self._restart()
        while self._pending and self._comp is not None:
            self._enqueue(self._pending.popleft())
        return True

    def _restart(self) -> None:
        try:
            self._comp = DriftCompensator(self.points, self._camera, self.params)
        except (DriftError, FilterError) as exc:
            self.diag.problem("ERROR", f"cannot compensate: {exc}", "config_errors")
            self._comp = None
            self._pending.extendleft(msg for msg, _, _ in reversed(self._held))  # kept for a good camera_info
            self._held.clear()
            return
        for sample in self._pending_telemetry:
            self._comp.add_telemetry(sample)
        self.diag.state("OK", "compensating")

    def _on_telemetry(self, topic: str, msg) -> None:
        try:
            sample = msg_to_telemetry(topic, msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"telemetry ignored: {exc}", "bad_telemetry")
            return
        self.diag.count("telemetry_in")
        self._take_decision()
        if (sample := self._gate.admit(sample)) is None:
            return  # refused by the telemetry check
        self._pending_telemetry.append(sample)  # kept for a restart (new camera_info)
        self._telemetry_since_tracks.append(sample)
        if self._newest_telemetry_ns is None or sample.stamp_ns > self._newest_telemetry_ns:
            self._newest_telemetry_ns = sample.stamp_ns
        if self._comp is not None:
            try:
                self._comp.add_telemetry(sample)
            except DriftError as exc:
                self.diag.problem("WARN", f"telemetry ignored: {exc}", "bad_telemetry")
            if self._held:
                self._release()

    def _on_tracks(self, msg: PointCloud2) -> None:
        self.diag.count("tracks_in")
        # Telemetry published before this frame's image may still wait in its queue (the
        # executor serves one message per subscription per wait): take it first, so the
        # compensator sees the inputs in the order the offline path does.
        for topic, sub in self._telemetry_subs.items():
            for pending in take_delivered(sub):
                self._on_telemetry(topic, pending)
        self._updates.poll()  # the tracker publishes a points change it took before that image's tracks
        if self._comp is None:
            if len(self._pending) >= self.max_pending:
                self._pending.popleft()
                self.diag.problem("WARN", "no camera_info yet: oldest waiting tracks dropped", "dropped_no_camera_info")
            self._pending.append(msg)
            return
        self._enqueue(msg)

    # ---- waiting for the frame's telemetry ----
    def _enqueue(self, msg: PointCloud2) -> None:
        try:
            tracks = msg_to_tracks(msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"tracks dropped: {exc}", "dropped_bad_tracks")
            return
        self._held.append((msg, tracks, time.monotonic_ns()))
        self._release()

    def _telemetry_covers(self, stamp_ns: int) -> bool:
        """True if the telemetry up to the frame's horizon (stamp + lead) has arrived, or none is to be waited for."""
        comp = self._comp
        if self.params.mode not in ("telemetry", "fused") or comp.lead_ns == 0:
            return True
        buf = comp.telemetry
        newest = buf.newest_ns()
        if newest is None or newest < stamp_ns - buf.timeout_ns:
            return True  # no telemetry (yet, or the link is down): it could not serve this frame
        horizon = comp.horizon_ns(stamp_ns)
        streaming = (n for f in buf.FIELDS if (n := buf.newest_ns(f)) is not None and n >= newest - buf.timeout_ns)
        return all(n >= horizon for n in streaming)

    def _release(self, force: bool = False) -> None:
        """Compensate the held frames, oldest first, whose telemetry is there or whose wait is over."""
        wait_ns = int(self.telemetry_wait_s * 1e9)
        while self._held and self._comp is not None:
            msg, tracks, arrived_ns = self._held[0]
            waited_ns = time.monotonic_ns() - arrived_ns
            covered = self._telemetry_covers(tracks.stamp_ns)
            if not (covered or force or waited_ns >= wait_ns):
                break
            self._held.popleft()
            if not covered:
                self.diag.count("telemetry_wait_timeouts")
            self.diag.set("telemetry_wait_ms", waited_ns / 1e6)
            self._process(msg, tracks)
        self.diag.set("held", len(self._held))
        if self._held and self._comp is not None:
            left_ns = wait_ns - (time.monotonic_ns() - self._held[0][2])
            self._wait_timer.timer_period_ns = max(left_ns, 1_000_000)
            self._wait_timer.reset()
        else:
            self._wait_timer.cancel()

    def _on_behind(self, msg: PointCloud2) -> None:
        self.diag.problem("WARN", f"tracks {stamp_ns_of(msg.header)} dropped: behind the input (this node, or the "
                          f"executor it shares, is too slow; {self._inbox.depth} newer waiting)", "dropped_behind")

    def close(self) -> None:
        """Compensate the tracks still queued and the frames waiting for telemetry with what there is (shutdown)."""
        self._checker.shutdown(wait=False, cancel_futures=True)
        if not self.context.ok():
            return
        self._inbox.handle_all()
        if self._held:
            self._release(force=True)
        self._flush()

    def _flush(self) -> None:
        """Output the frames the compensator holds back (the stream stopped, a restart, shutdown)."""
        self._flush_timer.cancel()
        if self._comp is not None:
            for frame in self._comp.flush():
                self._publish(frame)

    # ---- per frame ----
    def _process(self, msg: PointCloud2, tracks: TrackFrame) -> None:
        last = self._comp.last_stamp_ns
        if last is not None and tracks.stamp_ns < last - RESTART_JUMP_NS:
            self.diag.problem("WARN", "tracks stamp jumped back: drift compensation restarts", "restarts")
            # the telemetry of the new pass is what came since the previous tracks
            self._pending_telemetry = deque(self._telemetry_since_tracks, maxlen=10000)
            self._flush()
            self._restart()
        self._telemetry_since_tracks.clear()
        # /bladevib/points_applied: the tracker restarted at this image
        if (changed := self._updates.take(tracks.stamp_ns)) is not None:
            self.diag.set("points_late", self._updates.late)
            self._flush()
            self.points, self.blade_index = changed, [i for i, p in enumerate(changed.points) if not p.is_fixed]
            self._restart()
            self._gate = TelemetryGate(self.points, self.params)
        self._check_telemetry(tracks)
        try:
            frame = self._comp.update(tracks)
        except (DriftError, FilterError) as exc:  # FilterError: a cut-off above the stamps' Nyquist rate
            self.diag.problem("WARN", f"tracks dropped: {exc}", "dropped_bad_tracks")
            return
        self._headers.append(msg.header)
        if frame is not None:
            self._publish(frame)
        if self.params.smoothing_lag_frames:
            self._flush_timer.reset()

    def _check_telemetry(self, tracks: TrackFrame) -> None:
        """Start the telemetry check in the worker thread when one is due. One runs at a time: one that falls due
        meanwhile is skipped (the next comes ``recheck_s`` later)."""
        self._take_decision()
        if (due := self._gate.add_tracks(tracks)) is not None and self._running is None:
            self._running = (self._gate, due, self._checker.submit(due.run, self._camera))

    def _take_decision(self) -> None:
        """A finished check's decision, on /diagnostics; a refusal or a clock correction is a problem (logged
        when the decision changes). Taken in the node's own thread, at the next frame or sample."""
        if self._running is None or not self._running[2].done():
            return
        gate, due, future = self._running
        self._running = None
        try:
            decision = future.result()
        except Exception as exc:  # raised in the worker: a check that fails must not stop the node
            self.diag.problem("WARN", f"telemetry check failed: {exc}", "telemetry_check_errors")
            return
        if gate is not self._gate or not gate.decide(due, decision):
            return  # made on frames the node has left since (a replay that started over, new points)
        for key, value in gate.summary().items():
            self.diag.set(key, value)
        if decision.warning:
            self.diag.problem("WARN", decision.warning, "telemetry_check_warnings", log=gate.changed)

    def _publish(self, frame) -> None:
        header = self._headers.popleft()  # frames come out in the order they went in
        self._pub.publish(displacement_to_msg(header, frame, self.blade_index))
        drift = Vector3Stamped(header=header)
        drift.vector.x, drift.vector.y, drift.vector.z = frame.drift_x_px, frame.drift_y_px, frame.mm_per_px
        self._drift_pub.publish(drift)
        self.diag.count("frames_out")
        self._report(frame)

    def _report(self, frame) -> None:
        for flag, on in frame.quality.items():
            if on:
                self.diag.count(f"q_{flag}")
        self.diag.set("valid_points", int(frame.valid.sum()))
        self.diag.set("mm_per_px", float(frame.mm_per_px))
        self.diag.set("depth_ratio", float(self._comp.depth_ratio))
        self.diag.set("telemetry_latency_ms", 1e3 * (self.params.telemetry_latency_s + self._comp.latency_s))
        self.diag.set("latency_corr", float(self._comp.latency_corr))
        for field, half_width_s in self._comp.attitude_smoothing_s_by_field.items():
            self.diag.set(f"smoothing_s_{field}", half_width_s)
        if self._newest_telemetry_ns is not None:
            self.diag.set("telemetry_age_ms", (frame.stamp_ns - self._newest_telemetry_ns) / 1e6)
        if frame.quality.get("fixed_points_lost"):
            self.diag.count("fixed_points_lost")
        if not frame.valid.any():
            self.diag.state("WARN", "no valid displacement: " + ", ".join(k for k, v in frame.quality.items() if v))
        elif frame.quality.get("bridging"):
            self.diag.state("WARN", "fixed points lost: telemetry carries the drift")
        else:
            self.diag.state("OK", "compensating")


def main(args=None) -> int:
    return node_main("drift_compensator", DriftCompensatorNode, args)
