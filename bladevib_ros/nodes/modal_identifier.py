"""``modal_identifier``: sliding-window modal identification of the blade displacement.

Subscribes (sensor-data QoS, a 120-deep queue that counts what overflows it)
``displacement`` (PointCloud2, nodes/messages.py). Publishes (reliable), once per window
(every ``hop_s`` of stamp time), ``modes`` (PointCloud2, one point per mode sorted by
frequency: ``frequency_hz``, ``damping_ratio``, covs, ``snr_db``, baseline fields,
``track_id``, ``possible_alias``, ``shape_<point id>``; empty = no stable mode) and
``modes/json`` (the window's modal.json). Fields and diagnostics:
docs/nodes/modal_identifier.md and :class:`ModalIdentifierNode`.
"""
from __future__ import annotations

import time

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String

from bladevib_ros.core.modal import SETTINGS, ModalResult, SlidingModalIdentifier, modal_settings
from bladevib_ros.errors import InputError
from bladevib_ros.io.modal_json import read_modal_json, to_json
from bladevib_ros.io.points import load_points
from bladevib_ros.nodes.common import PUBLISHER_DEPTH, Diagnostics, LeanNode, declare, declare_settings
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.inbox import Inbox
from bladevib_ros.nodes.messages import modes_to_msg, msg_to_displacement, stamp_ns_of
from bladevib_ros.nodes.points_topic import PointsUpdates

DISPLACEMENT_QUEUE = 120  # displacement messages (2 s at 60 fps) the node may fall behind before it drops the oldest
class ModalIdentifierNode(LeanNode):
    """Identifies every window of ``displacement`` and publishes ``modes`` and ``modes/json``.

    ``modes``: header stamp = the window's last sample, frame_id of the input; fields
    ``frequency_hz, damping_ratio, frequency_cov, damping_cov, snr_db, baseline_shift_pct,
    baseline_mac`` (f8, NaN without baseline), ``track_id`` (u4), ``possible_alias`` (u1), then
    ``shape_<point id>`` (f8) per blade point. An empty cloud (width 0) means a window was
    analysed and no mode is stable. Diagnostics: WARN when a mode shifted past
    ``alarm_shift_pct`` against the baseline, or when no mode is stable in the last window; bad
    messages are counted and reported, the node keeps running.
    """

    def __init__(self, **kwargs):
        super().__init__("modal_identifier", **kwargs)
        points_file = declare(self, "points_file", "", "points.yaml: names of the displacement point ids (required)")
        axis = declare(self, "measure_axis", "", "x or y; '' = measure_axis of points_file")
        baseline_file = declare(self, "baseline_file", "", "modal.json of a previous inspection ('' = none)")
        settings = modal_settings(declare_settings(self, SETTINGS))
        self.window_s, self.hop_s = settings.window_s, settings.hop_s
        if not points_file:
            raise InputError("parameter points_file is required (names of the displacement points)")
        cfg = load_points(points_file)
        self.axis = axis or cfg.measure_axis
        if self.axis not in ("x", "y"):
            raise InputError(f"measure_axis must be x or y, got {self.axis!r}")
        self.ids_by_index = cfg.ids
        self.blade_ids = [p.id for p in cfg.blade]
        baseline = read_modal_json(baseline_file) if baseline_file else None
        self.slider = SlidingModalIdentifier(self.blade_ids, settings.params, self.window_s, self.hop_s, baseline)
        self._new_slider = lambda ids: SlidingModalIdentifier(ids, settings.params, self.window_s, self.hop_s, baseline)
        self.diag = Diagnostics(self)
        self.diag.state("OK", f"buffering the first {self.window_s:g} s window")
        self.diag.set("baseline", baseline_file or "none")
        self._updates = PointsUpdates(self, lambda text: self.diag.problem("WARN", text, "bad_messages"))
        self._pub = self.create_publisher(PointCloud2, "modes", PUBLISHER_DEPTH)
        self._pub_json = self.create_publisher(String, "modes/json", PUBLISHER_DEPTH)
        # a window's identification takes 30-100 ms, i.e. 2-6 frames at 60 fps: a deep queue keeps them, what
        # still overflows it is counted (a 5-deep sensor-data queue lost 15 of 1412 samples in the graph bench)
        self._inbox = Inbox(self, PointCloud2, "displacement", self._on_displacement, self._on_behind,
                            depth=DISPLACEMENT_QUEUE)

    def _on_behind(self, msg: PointCloud2) -> None:
        self.diag.problem("WARN", f"displacement {stamp_ns_of(msg.header)} dropped: behind the input (this node, or "
                          f"the executor it shares, is too slow; {self._inbox.depth} newer waiting)", "dropped_behind")

    def close(self) -> None:
        """At shutdown: the samples still queued go into the window (a window they complete is identified)."""
        if self.context.ok():
            self._inbox.handle_all()

    def _on_displacement(self, msg: PointCloud2) -> None:
        if (changed := self._updates.take(stamp_ns_of(msg.header))) is not None:  # /bladevib/points: a new window
            self.ids_by_index, self.blade_ids = changed.ids, [p.id for p in changed.blade]
            self.slider = self._new_slider(self.blade_ids)
        try:
            frame = msg_to_displacement(msg, self.ids_by_index)
        except (ValueError, IndexError) as exc:
            self.diag.problem("WARN", f"displacement message ignored: {exc}", "bad_messages")
            return
        values = np.full(len(self.blade_ids), np.nan)
        d = frame.dx_mm if self.axis == "x" else frame.dy_mm
        for pid, v, ok in zip(frame.ids, d, frame.valid):
            if ok and pid in self.blade_ids:
                values[self.blade_ids.index(pid)] = v
        self.diag.count("samples")
        t0 = time.perf_counter()
        n_bad = self.slider.n_out_of_order
        result = self.slider.update(frame.stamp_ns * 1e-9, values)
        if self.slider.n_out_of_order > n_bad:
            self.diag.problem("WARN", "displacement stamp not after the previous one: ignored", "out_of_order")
            return
        if self.slider.last_error:
            self.diag.problem("WARN", f"window not analysed: {self.slider.last_error}", "failed_windows")
        if result is None:
            return
        self.diag.count("windows")
        self.diag.set("window_ms", 1e3 * (time.perf_counter() - t0))
        self._publish(msg.header, result)

    def _publish(self, in_header: Header, result: ModalResult) -> None:
        header = Header(frame_id=in_header.frame_id)
        header.stamp = in_header.stamp
        self._pub.publish(modes_to_msg(header, result))
        self._pub_json.publish(String(data=to_json(result)))
        rep = result.sampling
        # frames missing from the input stream (dropped upstream or by the camera): a value, not this node's drops
        self.diag.set("missing_frames_in_window", rep.n_dropped_frames)
        self.diag.set("jitter_rms_ms", 1e3 * rep.jitter_rms_s)
        self.diag.set("excitation", result.excitation)
        self.diag.set("modes", ", ".join(f"{md.frequency_hz:.4g} Hz" + (f" [{', '.join(md.flags)}]" if md.flags else "")
                                         for md in result.modes) or "none")
        self.diag.set("warnings", "; ".join(result.warnings) or "none")  # e.g. the band raised to 10 cycles
        if not result.modes:
            self.diag.state("WARN", "no stable mode in the last window")
        elif result.alarm:
            moved = [md for md in result.modes if md.baseline and md.baseline["alarm"]]
            self.diag.state("WARN", "shift vs baseline: " + ", ".join(
                f"{md.frequency_hz:.4g} Hz {md.baseline['shift_pct']:+.2f} %" for md in moved))
        else:
            self.diag.state("OK", f"{len(result.modes)} modes")


def main(args=None) -> int:
    return node_main("modal_identifier", ModalIdentifierNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
