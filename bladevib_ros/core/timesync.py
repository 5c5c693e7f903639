"""Autopilot time (``time_boot_ms`` / ``time_usec``) onto the host (ROS) clock.

Two estimators of ``offset_ns = t_host - t_autopilot`` (ns): :class:`TimesyncFilter`, the
MAVLink TIMESYNC handshake and Holt filter as PX4 implements it
(``src/modules/mavlink/mavlink_timesync.cpp`` / ``lib/timesync``), and
:class:`EnvelopeOffset`, the lower envelope of ``t_recv - t_autopilot`` for links and logs
without TIMESYNC. :class:`BootClock` combines them and detects autopilot reboots.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

MAX_RTT_NS = 10_000_000
MAX_DEVIATION_NS = 100_000_000
MAX_CONSECUTIVE_OUTLIERS = 5
CONVERGENCE_WINDOW = 500
WARMUP_SAMPLES = 10
GAIN_INITIAL = 0.05
GAIN_FINAL = 0.003


@dataclass
class TimesyncStats:
    samples: int = 0  # accepted
    rejected_rtt: int = 0
    outliers: int = 0
    resets: int = 0
    unmatched: int = 0  # replies whose ts1 we did not send
    last_rtt_ns: int = 0


class TimesyncFilter:
    """PX4's TIMESYNC offset/skew filter.

    The host sends ``ts1 = t_host``; the autopilot echoes it with ``tc1 = t_autopilot``. With
    the reply received at ``now``::

        rtt    = now - ts1
        offset = (ts1 + now - 2 tc1) / 2         (symmetric-delay assumption)

    Samples with ``rtt > 10 ms`` are rejected (the asymmetry error is at most rtt/2). The rest
    feed a double-exponential (Holt) filter with a skew term::

        o_k = a x_k + (1 - a)(o_{k-1} + s_{k-1})
        s_k = b (o_k - o_{k-1}) + (1 - b) s_{k-1}

    whose gains fall from 0.05 to 0.003 over the first 500 samples with PX4's schedule
    ``p = 1 - exp((1 - 1/(1 - k/500)) / 2)``. A sample > 100 ms from the estimate after
    convergence is an outlier; 5 consecutive outliers reset the filter (clock jump or
    reboot). Replies are matched by the echoed ``ts1`` (ArduPilot's TIMESYNC has no target
    fields).

    One addition to PX4: during the first ``WARMUP_SAMPLES`` the estimate is the sample with
    the smallest RTT so far (the NTP clock-filter rule) instead of the first sample, whose
    round trip is often slow while the link starts; the filter then runs from that state and
    the estimate is used ("converged") from then on. Before the 500-sample window, a single
    sample > 100 ms off restarts the filter at once (a reboot or clock step).
    """

    def __init__(self, max_pending: int = 64):
        self.stats = TimesyncStats()
        self._pending: deque[int] = deque(maxlen=max_pending)
        self.reset()

    def reset(self) -> None:
        self.offset_ns = 0.0
        self.skew_ns = 0.0  # offset change per accepted sample
        self.sequence = 0
        self._consecutive_outliers = 0
        self._best_rtt_ns = None

    @property
    def valid(self) -> bool:
        return self.sequence > 0

    @property
    def converged(self) -> bool:
        """Usable once the warm-up is over (PX4 uses every estimate; its 500-sample window is for the gains)."""
        return self.sequence >= WARMUP_SAMPLES

    def request(self, now_ns: int) -> int:
        """Register an outgoing request; returns the ``ts1`` to send."""
        self._pending.append(int(now_ns))
        return int(now_ns)

    def gains(self) -> tuple[float, float]:
        if self.sequence >= CONVERGENCE_WINDOW:
            return GAIN_FINAL, GAIN_FINAL
        progress = self.sequence / CONVERGENCE_WINDOW
        p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
        g = p * GAIN_FINAL + (1.0 - p) * GAIN_INITIAL
        return g, g

    def reply(self, ts1_ns: int, tc1_ns: int, now_ns: int) -> bool:
        """Process a reply (``tc1 != 0``) received at ``now_ns``; True if the sample was used."""
        if ts1_ns not in self._pending:
            self.stats.unmatched += 1
            return False
        self._pending.remove(ts1_ns)
        rtt_ns = now_ns - ts1_ns
        self.stats.last_rtt_ns = rtt_ns
        if rtt_ns < 0 or rtt_ns > MAX_RTT_NS:
            self.stats.rejected_rtt += 1
            return False
        sample = (ts1_ns + now_ns - 2 * tc1_ns) / 2.0
        if self.sequence >= CONVERGENCE_WINDOW and abs(sample - self.offset_ns) > MAX_DEVIATION_NS:
            self.stats.outliers += 1
            self._consecutive_outliers += 1
            if self._consecutive_outliers >= MAX_CONSECUTIVE_OUTLIERS:
                self.stats.resets += 1
                self.reset()
            return False
        if self.valid and abs(sample - self.offset_ns) > MAX_DEVIATION_NS and self.sequence < CONVERGENCE_WINDOW:
            # Before convergence a jump this large is a reboot or clock step: restart at once.
            self.stats.resets += 1
            self.reset()
        alpha, beta = self.gains()
        if self.sequence < WARMUP_SAMPLES:
            if self._best_rtt_ns is None or rtt_ns < self._best_rtt_ns:
                self._best_rtt_ns = rtt_ns
                self.offset_ns, self.skew_ns = sample, 0.0
        else:
            previous = self.offset_ns
            self.offset_ns = alpha * sample + (1.0 - alpha) * (self.offset_ns + self.skew_ns)
            self.skew_ns = beta * (self.offset_ns - previous) + (1.0 - beta) * self.skew_ns
        self.sequence += 1
        self._consecutive_outliers = 0
        self.stats.samples += 1
        return True


class EnvelopeOffset:
    """Sliding-window minimum of ``t_recv - t_autopilot`` (lower envelope), O(1) amortised.

    Every message gives ``d = t_recv - t_autopilot = offset + latency`` with latency >= 0, so
    the minimum over a window estimates ``offset + min latency``; the sliding window keeps
    it following clock skew.
    """

    def __init__(self, window_ns: int = 10_000_000_000):
        self.window_ns = int(window_ns)
        self._q: deque[tuple[int, int]] = deque()  # (recv_ns, d_ns), d increasing

    def reset(self) -> None:
        self._q.clear()

    def add(self, recv_ns: int, autopilot_ns: int) -> None:
        d = int(recv_ns) - int(autopilot_ns)
        while self._q and self._q[-1][1] >= d:
            self._q.pop()
        self._q.append((int(recv_ns), d))
        while self._q[0][0] < recv_ns - self.window_ns:
            self._q.popleft()

    @property
    def valid(self) -> bool:
        return bool(self._q)

    @property
    def offset_ns(self) -> int:
        return self._q[0][1]


class BootClock:
    """Maps autopilot boot time onto the host clock, TIMESYNC first, envelope otherwise.

    ``observe(autopilot_ns, recv_ns)`` is called for every time-stamped message;
    it returns True when a reboot (time going backwards) was detected, after
    resetting both estimators.

    A reboot: autopilot time going backwards by more than ``reboot_backstep_ms`` (it restarts
    near zero).
    """

    def __init__(self, reboot_backstep_ms: float = 1000.0, envelope_window_s: float = 10.0):
        self.timesync = TimesyncFilter()
        self.envelope = EnvelopeOffset(int(envelope_window_s * 1e9))
        self.reboot_backstep_ns = int(reboot_backstep_ms * 1e6)
        self.reboots = 0
        self._last_autopilot_ns: int | None = None

    def observe(self, autopilot_ns: int, recv_ns: int) -> bool:
        rebooted = (self._last_autopilot_ns is not None
                    and autopilot_ns < self._last_autopilot_ns - self.reboot_backstep_ns)
        if rebooted:
            self.reboots += 1
            self.timesync.reset()
            self.envelope.reset()
        self._last_autopilot_ns = autopilot_ns
        self.envelope.add(recv_ns, autopilot_ns)
        return rebooted

    def observe_timesync_clock(self, tc1_ns: int, now_ns: int) -> bool:
        """The autopilot's clock from a TIMESYNC reply also reveals a reboot."""
        return self.observe(tc1_ns, now_ns)

    @property
    def source(self) -> str:
        if self.timesync.converged:
            return "timesync"
        return "envelope" if self.envelope.valid else "none"

    @property
    def offset_ns(self) -> float | None:
        if self.timesync.converged:
            return self.timesync.offset_ns
        return float(self.envelope.offset_ns) if self.envelope.valid else None

    def to_host_ns(self, autopilot_ns: int) -> int | None:
        offset = self.offset_ns
        return None if offset is None else int(round(autopilot_ns + offset))
