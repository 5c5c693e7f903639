"""What the live console shows, gathered from the graph's messages (no ROS here: ``nodes/console.py`` feeds it).

:class:`ConsoleState` keeps the latest overlay frame, the displacement along
``measure_axis`` of every blade point over the last ``TRACE_S`` seconds, the
latest modes, drift and telemetry state and the nodes' alarms; the web server
reads :meth:`ConsoleState.update` (what is new since a client's cursor) and
:meth:`ConsoleState.apply_click` validates a click into a points change. All
methods take the lock: the ROS executor writes, the server's threads read.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from bladevib_ros.core.types import DisplacementFrame, PointsConfig, PointSpec
from bladevib_ros.io.points import PointsChange, check_inside

TRACE_S = 20.0  # seconds of displacement kept for the traces
SPECTRUM_S = 10.0  # the spectrum is of the last this many seconds
SPECTRUM_BINS = 256  # at most this many frequencies are sent
SPECTRUM_EVERY_S = 1.0
MAX_SAMPLES = 60 * 120  # samples kept whatever the rate
NEW_POINT_SIZE_PX = 32
CLIENT_IDLE_S = 3.0  # a page that has not read the state for this long is gone


@dataclass
class Click:
    """A point added or moved from the console, and when its first valid displacement (from the change) came back."""

    point_id: str
    wall_s: float
    from_stamp_ns: int
    latency_s: float | None = None


class ConsoleState:
    def __init__(self, points: PointsConfig, clock=time.monotonic):
        self._lock = threading.Lock()
        self._clock = clock
        self.points = points  # the latest set, with the clicks already sent
        self.applied = points  # the set the displacement messages are in (changes apply at their stamp)
        self.frame_jpeg: bytes = b""
        self.frame_seq = 0
        self.frame_stamp_ns = 0
        self.image_size: tuple[int, int] | None = None  # (width, height) of the rectified image
        self.newest_stamp_ns: int | None = None  # of the tracks: clicks apply after it
        self.tracked: list[list[float] | None] = []  # [x, y] px of each point in the newest tracks (None: not valid)
        self._samples: deque[tuple[int, float, dict[str, float]]] = deque(maxlen=MAX_SAMPLES)
        self._seq = 0
        self._t0_ns: int | None = None
        self.modes: list[dict] = []
        self.modes_stamp_s: float | None = None
        self.drift: dict = {}
        self.statuses: dict[str, dict] = {}
        self.clicks: list[Click] = []
        self._spectrum_doc: dict = {"freq_hz": [], "amplitude_mm": {}}
        self._spectrum_at: float | None = None
        self._spectrum_ids: list[str] = []
        self._spectrum_seq = 0
        self._read_s: float | None = None  # when a page last read the state

    # ---- writers (the ROS side) ----
    def set_frame(self, jpeg: bytes, stamp_ns: int) -> None:
        with self._lock:
            self.frame_jpeg, self.frame_stamp_ns = bytes(jpeg), stamp_ns
            self.frame_seq += 1

    def set_image_size(self, width: int, height: int) -> None:
        with self._lock:
            self.image_size = (int(width), int(height))

    def set_tracks(self, stamp_ns: int, x_px: np.ndarray, y_px: np.ndarray, valid: np.ndarray) -> None:
        """The newest tracks: their stamp (a click applies after it) and where the points are now."""
        with self._lock:
            self.newest_stamp_ns = stamp_ns if self.newest_stamp_ns is None else max(self.newest_stamp_ns, stamp_ns)
            self.tracked = [[round(float(x), 2), round(float(y), 2)] if ok else None for x, y, ok in zip(x_px, y_px, valid)]

    def set_applied(self, points: PointsConfig) -> None:
        with self._lock:
            self.applied = points

    def add_displacement(self, frame: DisplacementFrame) -> None:
        axis = self.applied.measure_axis
        values = frame.dx_mm if axis == "x" else frame.dy_mm
        with self._lock:
            if self._t0_ns is None:
                self._t0_ns = frame.stamp_ns
            row = {pid: float(v) for pid, v, ok in zip(frame.ids, values, frame.valid) if ok and math.isfinite(v)}
            self._seq += 1
            self._samples.append((self._seq, (frame.stamp_ns - self._t0_ns) * 1e-9, row))
            while self._samples and self._samples[-1][1] - self._samples[0][1] > TRACE_S:
                self._samples.popleft()
            now = self._clock()
            for click in self.clicks:
                if click.latency_s is None and click.point_id in row and frame.stamp_ns >= click.from_stamp_ns:
                    click.latency_s = now - click.wall_s

    def set_modes(self, doc: dict, stamp_s: float | None = None) -> None:
        keys = ("frequency_hz", "frequency_std_hz", "damping_ratio", "damping_std")
        modes = [{**{k: _number(m.get(k)) for k in keys}, "flags": [str(f) for f in m.get("flags", [])]}
                 for m in doc.get("modes", []) if isinstance(m, dict)]
        with self._lock:
            self.modes, self.modes_stamp_s = modes, stamp_s

    def set_drift(self, drift_x_px: float, drift_y_px: float, mm_per_px: float) -> None:
        with self._lock:
            self.drift = {"drift_x_px": _number(drift_x_px), "drift_y_px": _number(drift_y_px),
                          "mm_per_px": _number(mm_per_px)}

    def set_status(self, node: str, level: str, message: str, values: dict[str, str]) -> None:
        with self._lock:
            self.statuses[node] = {"level": level, "message": message, "values": dict(values)}

    # ---- the click ----
    def apply_click(self, doc: dict, lead_ns: int) -> PointsChange:
        """The change a click asks for: ``{x, y, role}`` adds a point, ``{id, x, y}`` moves point ``id``.

        (x, y) are px of the rectified image; the change applies from the newest tracked stamp
        + ``lead_ns``. Raises ValueError (bad numbers, role or id, no frame yet, outside the
        image: the message says which); a refused click changes nothing. A new point's id is
        the next free ``P<n>`` (blade) or ``F<n>`` (fixed); a moved one keeps its id, role and size.
        """
        x, y = doc.get("x"), doc.get("y")
        if isinstance(x, bool) or isinstance(y, bool) or not all(isinstance(v, (int, float)) for v in (x, y)):
            raise ValueError("x and y must be numbers")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("x and y must be finite")
        point_id, role = doc.get("id"), doc.get("role", "blade")
        if point_id is None and role not in ("blade", "fixed"):
            raise ValueError(f"role must be blade or fixed, not {role!r}")
        with self._lock:
            if self.image_size is None or self.newest_stamp_ns is None:
                raise ValueError("no frame tracked yet")
            if point_id is None:
                prefix = "F" if role == "fixed" else "P"
                k = 1
                while f"{prefix}{k}" in self.points.ids:
                    k += 1
                new = PointSpec(f"{prefix}{k}", role, float(x), float(y), NEW_POINT_SIZE_PX, NEW_POINT_SIZE_PX)
                points, moved = replace(self.points, points=self.points.points + (new,)), ()
            elif point_id in self.points.ids:
                points = replace(self.points, points=tuple(replace(p, x=float(x), y=float(y)) if p.id == point_id else p
                                                           for p in self.points.points))
                moved = (point_id,)
            else:
                raise ValueError(f"no point {point_id!r} to move")
            check_inside(points, *self.image_size)  # a PointsError (an InputError) says where
            change = PointsChange(points, self.newest_stamp_ns + lead_ns, moved)
            self.points = points
            self.clicks.append(Click(moved[0] if moved else points.points[-1].id, self._clock(), change.from_stamp_ns))
            return change

    def wants_frames(self) -> bool:
        """Whether a page has read the state lately (else the view need not draw for it)."""
        return self._read_s is not None and self._clock() - self._read_s < CLIENT_IDLE_S

    # ---- readers (the web side) ----
    def update(self, cursor: int, spectrum_seq: int = -1) -> dict:
        """What is new since ``cursor`` (a previous update's ``cursor``; 0 = everything kept); the
        ``spectrum`` only when it is not the one numbered ``spectrum_seq`` (that update's)."""
        with self._lock:
            self._read_s = self._clock()
            samples = [s for s in self._samples if s[0] > cursor] if cursor < self._seq else []
            ids = [p.id for p in self.applied.blade]
            return {
                "cursor": self._seq,
                "frame_seq": self.frame_seq,
                "frame_stamp_s": self.frame_stamp_ns * 1e-9,
                "image_size": self.image_size,
                "measure_axis": self.applied.measure_axis,
                "points": [{"id": p.id, "role": p.role, "x": p.x, "y": p.y} for p in self.points.points],
                "tracked": self.tracked,
                "trace_ids": ids,
                "samples": [[round(t, 6)] + [_number(row.get(pid)) for pid in ids] for _, t, row in samples],
                **self._cached_spectrum(ids, spectrum_seq),
                "modes": self.modes,
                "drift": self.drift,
                "telemetry": self._telemetry(),
                "alarms": [{"node": n, "level": s["level"], "message": s["message"]}
                           for n, s in sorted(self.statuses.items())
                           if s["level"] in ("WARN", "ERROR") and "alarm_count" not in s["values"]],  # not the summary
                "clicks": [{"id": c.point_id, "from_stamp_s": c.from_stamp_ns * 1e-9, "latency_s": c.latency_s}
                           for c in self.clicks],
            }

    def _cached_spectrum(self, ids: list[str], seq: int) -> dict:
        """``spectrum_seq`` and, unless the client has it (``seq``), ``spectrum``: computed anew at most
        every SPECTRUM_EVERY_S (updates come every 0.1 s)."""
        now = self._clock()
        if self._spectrum_at is None or now - self._spectrum_at >= SPECTRUM_EVERY_S or self._spectrum_ids != ids:
            self._spectrum_doc, self._spectrum_at, self._spectrum_ids = self._spectrum(ids), now, list(ids)
            self._spectrum_seq += 1
        out = {"spectrum_seq": self._spectrum_seq}
        return out if seq == self._spectrum_seq else {**out, "spectrum": self._spectrum_doc}

    def _spectrum(self, ids: list[str]) -> dict:
        """Amplitude spectrum (mm) of the last SPECTRUM_S s of each trace: Hann window, mean removed.

        The stamps are taken as evenly spaced at their median interval (a dropped frame
        shifts the later samples by one period: fine for a display, not for identification).
        """
        if not self._samples:
            return {"freq_hz": [], "amplitude_mm": {}}
        t_end = self._samples[-1][1]
        rows = [(t, row) for _, t, row in self._samples if t >= t_end - SPECTRUM_S]
        if len(rows) < 16:
            return {"freq_hz": [], "amplitude_mm": {}}
        dt = float(np.median(np.diff([t for t, _ in rows])))
        if not dt > 0:
            return {"freq_hz": [], "amplitude_mm": {}}
        n = len(rows)
        freq = np.fft.rfftfreq(n, dt)
        window = np.hanning(n)
        step = max(1, math.ceil(len(freq) / SPECTRUM_BINS))
        out = {}
        for pid in ids:
            v = np.array([row.get(pid, np.nan) for _, row in rows])
            ok = np.isfinite(v)
            if ok.sum() < n // 2:
                continue
            v = np.where(ok, v, np.nanmean(v)) - np.nanmean(v)
            amp = 2 * np.abs(np.fft.rfft(v * window)) / window.sum()
            out[pid] = [round(float(a), 6) for a in amp[::step]]
        return {"freq_hz": [round(float(f), 4) for f in freq[::step]], "amplitude_mm": out}

    def _telemetry(self) -> dict:
        drift = self.statuses.get("drift_compensator", {})
        bridge = self.statuses.get("mavlink_bridge")
        values = drift.get("values", {})
        keys = ("mode", "telemetry_age_ms", "telemetry_latency_ms", "held", "telemetry_wait_timeouts", "valid_points")
        out = {**self.drift, **{k: values[k] for k in keys if k in values},
               "state": drift.get("message", "no report yet")}
        out.update({k: v for k, v in values.items() if k.startswith("q_")})
        if bridge is not None:
            out["autopilot"] = f"{bridge['level']}: {bridge['message']}"
        return out


def _number(v) -> float | None:
    """A finite float, or None (JSON null) for NaN, inf, missing."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None
