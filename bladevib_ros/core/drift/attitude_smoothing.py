"""Attitude smoothing choice: each attitude field's fit half-width by leave-one-out cross-validation."""
from __future__ import annotations

import math

import numpy as np

from bladevib_ros.core.drift.local_fit import loo_errors
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer

ATTITUDE_HALF_WIDTHS_S = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)  # the choice is among these ...
SMOOTHING_HISTORY_S = 4.0  # ... once a field has this much of samples, from its newest SMOOTHING_WINDOW_S,
SMOOTHING_WINDOW_S = 30.0
SMOOTHING_EVERY_S = 4.0  # ... and again every this often


def choose_half_widths(telemetry: TelemetryBuffer, fields: dict[str, np.ndarray], upto_ns: int | None,
                       future_ns: int, default_s: float) -> dict[str, float] | None:
    """Each attitude field's half-width (s) among :data:`ATTITUDE_HALF_WIDTHS_S`: the one whose fit predicts
    the field's own samples best, leave-one-out (:func:`loo_errors`), over its newest
    :data:`SMOOTHING_WINDOW_S` up to ``upto_ns``, with the future side the frames get (``future_ns``:
    lead - latency), if it does so significantly better than ``default_s`` (:func:`significantly_better`).
    None until every field of ``fields`` (name -> the axes [m, 3] that count) has
    :data:`SMOOTHING_HISTORY_S` of samples.

    White attitude noise calls for a wide fit, the camera's own motion for a narrow one: a gimbal
    holds the camera's attitude smooth, a hard-mounted camera jitters at 0.5-2 Hz with the body.
    """
    widths_s = sorted({*ATTITUDE_HALF_WIDTHS_S, default_s})
    widths_ns = [int(round(h * 1e9)) for h in widths_s]
    chosen = {}
    for name, axes in fields.items():
        t, q = telemetry.samples(name, upto_ns)
        if len(t) < 20 or t[-1] - t[0] < SMOOTHING_HISTORY_S * 1e9:
            return None
        at = np.nonzero((t >= max(t[0] + widths_ns[-1], t[-1] - int(SMOOTHING_WINDOW_S * 1e9)))
                        & (t <= t[-1] - future_ns))[0]
        chosen[name] = significantly_better(
            [loo_errors(t, q, h, min(h, future_ns), at, axes) for h in widths_ns], widths_s, default_s)
    return chosen


def significantly_better(errors: list[np.ndarray], options: list, default):
    """The option whose paired errors are lowest on average, if that is below the default's by more than
    two standard errors of the difference; else the default. A few seconds of samples scatter the
    leave-one-out means by about as much as neighbouring half-widths differ."""
    base = errors[options.index(default)]
    best, best_mean = default, 0.0
    for option, e in zip(options, errors):
        d = e - base
        d = d[np.isfinite(d)]
        if len(d) < 20:
            continue
        mean = float(np.mean(d))
        if mean + 2.0 * float(np.std(d)) / math.sqrt(len(d)) < 0.0 and mean < best_mean:
            best, best_mean = option, mean
    return best
