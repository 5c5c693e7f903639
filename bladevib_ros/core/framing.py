"""Frame timing: dropped frames, duplicated stamps and stamps going backwards.

Cameras drop frames and jitter; a stamp that goes backwards (or repeats)
would fold the time series onto itself, so such a frame is refused, counted
and reported, and everything measured before it stays as it is.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class FrameClock:
    """Watches the header stamps of a frame stream.

    ``period_ns`` is learnt as the median of the first intervals (or given);
    a gap of k periods counts k - 1 dropped frames (rounded), so jitter of up
    to half a period is not mistaken for a drop.
    """

    period_ns: int | None = None
    last_stamp_ns: int | None = None
    accepted: int = 0
    dropped: int = 0
    backwards: int = 0
    duplicates: int = 0
    _intervals: list[int] | None = None

    def check(self, stamp_ns: int) -> str:
        """Classify a new stamp: "ok", "backwards" or "duplicate" (the latter two are to be skipped)."""
        if self.last_stamp_ns is not None:
            dt = stamp_ns - self.last_stamp_ns
            if dt == 0:
                self.duplicates += 1
                return "duplicate"
            if dt < 0:
                self.backwards += 1
                return "backwards"
            self._learn(dt)
            if self.period_ns:
                self.dropped += max(0, round(dt / self.period_ns) - 1)
        self.last_stamp_ns = stamp_ns
        self.accepted += 1
        return "ok"

    def _learn(self, dt_ns: int) -> None:
        if self._intervals is None:
            if self.period_ns:
                return
            self._intervals = []
        if len(self._intervals) < 15:
            self._intervals.append(dt_ns)
            self.period_ns = sorted(self._intervals)[len(self._intervals) // 2]
