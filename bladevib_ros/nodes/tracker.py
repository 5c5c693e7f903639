"""``tracker``: DSST + reference-LK tracking of the monitoring points in rectified images.

Subscribes (relative, sensor-data QoS) ``camera/image_rect`` (mono16 as undistort publishes it, mono8; bgr8/rgb8
converted to grey). Publishes (reliable) ``tracks`` (PointCloud2, the image's header: ``id``,
``x`` ``y`` in rectified px, ``scale`` relative to the first frame, ``confidence`` 0..1 valid
from 0.5, ``valid``, edge ``normal_x`` ``normal_y``; :mod:`bladevib_ros.nodes.messages`).
``points_file`` set at run time replaces the points (a file that does not load is
rejected). A change on ``/bladevib/points`` is taken at an image and published as taken on
``/bladevib/points_applied`` (:mod:`bladevib_ros.nodes.points_topic`). Faults and diagnostics: :class:`Tracker`.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String

from bladevib_ros.core.points_change import continue_from, forget_moved
from bladevib_ros.core.tracker import SETTINGS, FrameError, MultiPointTracker, tracker_params
from bladevib_ros.errors import InputError
from bladevib_ros.io.images import ImageDecodeError, image_to_array, to_mono
from bladevib_ros.io.points import check_inside, load_points
from bladevib_ros.nodes.common import PROBLEM_HOLD_S, PUBLISHER_DEPTH, Diagnostics, LeanNode, declare, declare_settings
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.inbox import FRAME_QUEUE_DEPTH, Inbox, LocalPublisher
from bladevib_ros.nodes.messages import stamp_ns_of, tracks_to_msg
from bladevib_ros.nodes.points_topic import APPLIED_TOPIC, TOPIC, PointsUpdates, change_text, make_publisher

FPS_SMOOTHING = 0.1  # exponential smoothing of the processing rate shown on /diagnostics


class Tracker(LeanNode):
    """Converts images to grey arrays, runs :class:`MultiPointTracker`, publishes PointCloud2 tracks.

    Setting ``points_file`` at run time re-initialises the tracker on the next image at the new
    positions; a file that does not load is rejected (the old points stay).

    Faults (reported on /diagnostics and counted, the node keeps running): undecodable or
    unsupported images; a stamp that goes backwards (dropped, or, if it jumps back by more
    than ``restart_jump_s`` as when a bag replay starts over, the tracker restarts at the
    configured points); a size change (the tracker restarts at the configured points on the
    new size); points outside the image (frames are dropped until valid points are set);
    images coming faster than they are tracked (the newest ``queue_depth`` wait, older ones
    are dropped and counted in ``dropped_behind``, those still waiting at shutdown in
    ``dropped_at_shutdown``: :mod:`bladevib_ros.nodes.inbox`). A fault holds its level on
    /diagnostics for ``PROBLEM_HOLD_S`` after it last happened
    (:class:`~bladevib_ros.nodes.common.Diagnostics`). Diagnostics values: ``fps``,
    ``track_ms``, ``valid_points``, ``lost_points``, ``lost_ids``, ``points_changes``, ``points_late``
    (changes that reached it after the image they were stamped for: taken at the next one).
    """

    def __init__(self, **kwargs):
        super().__init__("tracker", **kwargs)
        self.points_file = declare(self, "points_file", "", "points.yaml with the monitoring points (settable at run time)")
        values = declare_settings(self, SETTINGS)
        self.restart_jump_s = declare(self, "restart_jump_s", 1.0,
                                      "a stamp this far back restarts tracking (replay loop); less is a dropped frame",
                                      min_value=0.0, max_value=3600.0)
        self.queue_depth = declare(self, "queue_depth", FRAME_QUEUE_DEPTH, "images waiting while tracking is behind; the "
                                   "oldest beyond it is dropped (counted): latency stays within this many frame times",
                                   min_value=1, max_value=100)
        self.params = tracker_params(values)
        self.diag = Diagnostics(self, hold_s=PROBLEM_HOLD_S)
        self._tracker: MultiPointTracker | None = None
        self._last_stamp_ns: int | None = None
        self._last_wall: float | None = None
        self._fps = 0.0
        if not self.points_file:
            raise InputError("tracker: parameter points_file is required")
        self._set_points(load_points(self.points_file))  # a bad file at start-up is a configuration error
        self.add_on_set_parameters_callback(self._on_parameters)
        self._updates = PointsUpdates(self, lambda text: self.diag.problem("WARN", text, "rejected_points"), TOPIC)
        self._pub_applied = make_publisher(self, APPLIED_TOPIC)
        self._pub = LocalPublisher(self, PointCloud2, "tracks", PUBLISHER_DEPTH)
        self._inbox = Inbox(self, Image, "camera/image_rect", self._on_image, self._on_behind,
                            depth=self.queue_depth)
        self.diag.state("OK", "waiting for camera/image_rect")

    # ---- points ----
    def _set_points(self, points) -> None:
        self.points = points
        self._tracker = MultiPointTracker(points, self.params)
        self._checked = False  # inside-image check on the next frame
        self.diag.set("points", len(points.points))
        self.diag.set("points_file", str(self.points_file))

    def _on_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "points_file":
                try:
                    points = load_points(p.value)
                except InputError as exc:
                    self.diag.problem("WARN", f"points_file not changed: {exc}", "rejected_points")
                    return SetParametersResult(successful=False, reason=str(exc))
                self.points_file = p.value
                self._set_points(points)
                self.diag.count("points_replaced")
                self.get_logger().info(f"points replaced from {Path(p.value).name}: {len(points.points)} points")
        return SetParametersResult(successful=True)

    # ---- frames ----
    def _on_image(self, msg: Image) -> None:
        self.diag.count("frames_in")
        try:
            arr = image_to_array(msg)
            grey = to_mono(arr, msg.encoding.lower())
        except ImageDecodeError as exc:
            self.diag.problem("WARN", f"frame dropped: {exc}", "dropped_undecodable")
            return
        stamp_ns = stamp_ns_of(msg.header)
        if not self._stamp_ok(stamp_ns):
            return
        self._updates.poll()  # a change published before this image was handed over is due now, not at the next
        if (change := self._updates.take_change(stamp_ns)) is not None:  # /bladevib/points: restart at the new set
            pos_px = forget_moved(self.points, self._tracker.pos, change.moved)
            self._set_points(continue_from(self.points, pos_px, change.points))
            # before this image's tracks: the other nodes and a recording switch at this image, as the tracker did
            self._pub_applied.publish(String(data=change_text(change.points, stamp_ns, change.moved)))
            self.diag.count("points_changes")
            self.diag.set("points_late", self._updates.late)
        if not self._checked:
            try:
                check_inside(self.points, grey.shape[1], grey.shape[0])
            except InputError as exc:
                self.diag.problem("ERROR", f"frame dropped: {exc}; set points_file to points inside the image",
                                  "dropped_points_outside")
                return
            self._checked = True
        t0 = time.perf_counter()
        try:
            frame = self._tracker.update(grey, stamp_ns)
        except FrameError as exc:
            self.diag.problem("WARN", f"{exc}: tracking restarts at the configured points", "size_changes")
            self._set_points(self.points)
            self._last_stamp_ns = None
            self._on_image(msg)  # initialise on this frame (counted twice in frames_in: once per attempt)
            return
        t1 = time.perf_counter()
        self._pub.publish(tracks_to_msg(msg.header, frame))
        self._last_stamp_ns = stamp_ns
        self.diag.count("frames_out")
        self._report(frame, t1 - t0)

    def _on_behind(self, msg: Image) -> None:
        self.diag.problem("WARN", f"frame {stamp_ns_of(msg.header)} dropped: behind the input (tracking, or the "
                      f"executor it shares, is too slow; {self._inbox.depth} newer waiting)", "dropped_behind")

    def close(self) -> None:
        """At shutdown: frames still waiting are counted as dropped (never lost silently)."""
        if waiting := self._inbox.discard():
            self.diag.count("dropped_at_shutdown", waiting)

    def _stamp_ok(self, stamp_ns: int) -> bool:
        last = self._last_stamp_ns
        if last is None or stamp_ns > last:
            return True
        if last - stamp_ns > self.restart_jump_s * 1e9:
            self.diag.problem("WARN", f"stamp jumped back {(last - stamp_ns) / 1e9:.3f} s: tracking restarts",
                              "restarts")
            self._set_points(self.points)
            self._last_stamp_ns = None
            return True
        self.diag.problem("WARN", f"frame dropped: stamp {stamp_ns} not after the previous {last}", "dropped_stamp_order")
        return False

    def _report(self, frame, track_s: float) -> None:
        now = time.monotonic()
        if self._last_wall is not None and now > self._last_wall:
            rate = 1.0 / (now - self._last_wall)
            self._fps = rate if self._fps == 0 else (1 - FPS_SMOOTHING) * self._fps + FPS_SMOOTHING * rate
        self._last_wall = now
        lost = [pid for pid, ok in zip(self.points.ids, frame.valid) if not ok]
        self.diag.set("fps", float(self._fps))
        self.diag.set("track_ms", 1e3 * track_s)
        self.diag.set("valid_points", len(frame.valid) - len(lost))
        self.diag.set("lost_points", len(lost))
        self.diag.set("lost_ids", " ".join(lost))
        if lost:
            self.diag.state("WARN", f"{len(lost)} point(s) lost: {' '.join(lost)}")
        else:
            self.diag.state("OK", "tracking")


def main(args=None) -> int:
    return node_main("tracker", Tracker, args)


if __name__ == "__main__":
    sys.exit(main())
