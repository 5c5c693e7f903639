"""Look-ahead: which telemetry a frame may use (its horizon) and the instant it is queried at.

Autopilot stamps are late (mavros ~10-40 ms, the simulator 18 ms + jitter), so the sample after
the query instant stamp + latency is stamped up to one sample period later still; a frame uses
the samples stamped up to stamp + ``telemetry_lead_s`` and no later ones, so that offline, a
lockstep replay and live give the same result. Beyond the horizon the newest sample is held.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LookAhead:
    lead_ns: int  # telemetry_lead_s
    known_latency_s: float  # telemetry_latency_s: the stamps are late by this
    residual_latency_s: float = 0.0  # estimated (latency.LatencyEstimator)
    horizon_now_ns: int | None = None  # newest telemetry stamp the current frame may use

    def horizon_ns(self, stamp_ns: int) -> int:
        """Newest telemetry stamp that the frame stamped ``stamp_ns`` uses (stamp + ``telemetry_lead_s``)."""
        return int(stamp_ns) + self.lead_ns

    def latency_ns(self) -> int:
        """Known + estimated residual latency."""
        return int(round((self.known_latency_s + self.residual_latency_s) * 1e9))

    def query_ns(self, stamp_ns) -> np.ndarray:
        """Telemetry instant of a frame stamp: + known and estimated latency."""
        return np.asarray(stamp_ns, np.int64) + self.latency_ns()
