"""The telemetry check of a live stream: :func:`~bladevib_ros.core.telemetry_check.check_telemetry` on a
sliding window of the frames and telemetry seen so far, and the samples it lets through.

Offline, the whole record is checked before anything is fused. Live, the check needs
``first_check_s`` of frames first; until then samples pass as they come (so that an
aligned stream gives what the offline path gives), from then on each sample is passed
moved by the decided clock offset (s), or dropped while the telemetry is refused. The
check is repeated every ``recheck_s`` over the last ``window_s``: a stream that changes
(a reconnection to another vehicle, a clock step) is caught within that time. A check takes
tenths of a second: the gate hands it out (:class:`DueCheck`) for the caller to run where it
does not hold up the frames, and takes its decision back (:meth:`TelemetryGate.decide`).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

from bladevib_ros.core.drift import DriftParams
from bladevib_ros.core.telemetry_check import CheckParams, TelemetryCheck, check_telemetry, unused_by
from bladevib_ros.core.types import PointsConfig, TelemetrySample, TrackFrame


@dataclass(frozen=True)
class GateParams:
    first_check_s: float = 12.0  # frames seen before the first decision
    recheck_s: float = 10.0  # between decisions
    # frames (and the telemetry around them) each decision looks at: a check of 20 s at 60 fps takes ~0.6 s
    # of CPU on a loaded 2-core machine, so it is kept short and rare
    window_s: float = 20.0


@dataclass(frozen=True)
class DueCheck:
    """A check the gate wants made: its inputs, taken when it fell due, so it can run in another thread."""

    tracks: tuple[TrackFrame, ...]
    samples: tuple[TelemetrySample, ...]  # by stamp
    points: PointsConfig
    params: DriftParams
    check: CheckParams
    generation: int  # the gate's pass (a replay that starts over is another)

    def run(self, camera) -> TelemetryCheck:
        """:func:`~bladevib_ros.core.telemetry_check.check_telemetry` on these inputs (pure)."""
        return check_telemetry(list(self.tracks), list(self.samples), self.points, camera, self.params, self.check)


class TelemetryGate:
    """Feed it every sample (:meth:`admit`) and every frame's tracks (:meth:`add_tracks`) in arrival order."""

    def __init__(self, points: PointsConfig, params: DriftParams, check: CheckParams = CheckParams(),
                 gate: GateParams = GateParams()):
        self.points, self.params, self.check, self.gate = points, params, check, gate
        self.decision: TelemetryCheck | None = unused_by(params)  # None: not checked yet
        self.checks = 0
        self.changed = False  # the last check's decision differs from the one before (used, reason or offset)
        self._tracks: deque[TrackFrame] = deque()
        self._samples: deque[TelemetrySample] = deque()
        self._next_check_ns: int | None = None
        self._generation = 0  # passes started over (_restart)

    def admit(self, sample: TelemetrySample) -> TelemetrySample | None:
        """The sample to fuse (moved by the decided offset), or None while the telemetry is refused."""
        self._samples.append(sample)
        if self.decision is None:
            return sample
        if not self.decision.used:
            return None
        shift_ns = int(round(self.decision.offset_s * 1e9))
        return sample if shift_ns == 0 else replace(sample, stamp_ns=sample.stamp_ns - shift_ns)

    def add_tracks(self, tracks: TrackFrame) -> DueCheck | None:
        """Record a frame; the check to make when one is due (its decision goes to :meth:`decide`), else None."""
        if self._tracks and tracks.stamp_ns < self._tracks[-1].stamp_ns:
            self._restart()  # a replay started over: the window would mix two passes
        if unused_by(self.params) is not None:
            return None  # as offline: a mode that fuses no telemetry gets none
        self._tracks.append(tracks)
        first_ns = self._tracks[0].stamp_ns
        if self._next_check_ns is None:
            self._next_check_ns = first_ns + int(self.gate.first_check_s * 1e9)
        if tracks.stamp_ns < self._next_check_ns:
            return None
        self._next_check_ns = tracks.stamp_ns + int(self.gate.recheck_s * 1e9)
        self._trim(tracks.stamp_ns)
        if not self._samples:
            return None  # no telemetry: nothing to decide (and nothing is fused)
        samples = tuple(sorted(self._samples, key=lambda s: s.stamp_ns))
        return DueCheck(tuple(self._tracks), samples, self.points, self.params, self.check, self._generation)

    def decide(self, due: DueCheck, decision: TelemetryCheck) -> bool:
        """Take the decision of a check this gate handed out; False (left alone) if the gate started over
        since it fell due."""
        if due.generation != self._generation:
            return False
        before = self.decision
        self.decision = decision
        self.checks += 1
        self.changed = before is None or (before.used, before.reason, before.offset_s) != (
            decision.used, decision.reason, decision.offset_s)
        return True

    def summary(self) -> dict[str, str]:
        """The decision as diagnostic key/values (``telemetry_check`` and its figures)."""
        d = self.decision
        if d is None:
            return {"telemetry_check": f"pending (first after {self.gate.first_check_s:g} s of frames)"}
        out = {"telemetry_check": ("fused: " if d.used else "refused: ") + d.reason,
               "telemetry_offset_s": f"{d.offset_s:.4f}",
               "telemetry_overlap": f"{d.overlap_fraction:.2f}", "telemetry_checks": str(self.checks)}
        if d.agreement is not None:
            out["telemetry_agreement"] = f"{d.agreement:.3f}"
        if d.contrast is not None:
            out["telemetry_contrast"] = f"{d.contrast:.2f}"
        return out

    def _trim(self, now_ns: int) -> None:
        """Frames of the last ``window_s``; telemetry of as long plus the offsets searched on either side."""
        start_ns = now_ns - int(self.gate.window_s * 1e9)
        while self._tracks and self._tracks[0].stamp_ns < start_ns:
            self._tracks.popleft()
        # by the telemetry's own newest stamp: a stream far off the images' clock is kept, and refused
        newest_ns = max(s.stamp_ns for s in self._samples) if self._samples else 0
        oldest_ns = newest_ns - int((self.gate.window_s + 2 * self.check.max_offset_s) * 1e9)
        while self._samples and self._samples[0].stamp_ns < oldest_ns:
            self._samples.popleft()

    def _restart(self) -> None:
        self._tracks.clear()
        self._samples.clear()
        self._next_check_ns = None
        self._generation += 1
        self.decision = unused_by(self.params)
