"""Fixed-lag Rauch-Tung-Striebel smoothing of the scale and rotation filters' steps."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bladevib_ros.core.drift.state import Unfinished


@dataclass
class _Step:
    """One frame of a scale or rotation filter (:class:`~.kalman.CVKalman`): its state (value, rate) and
    covariance after the prediction, None where the state came from elsewhere (telemetry, a gap's
    dropped trend), the time step, and the state after the measurement."""

    prior: tuple[tuple[float, float], tuple[float, float, float, float]] | None
    dt: float
    post: tuple[tuple[float, float], tuple[float, float, float, float]]
    modelled: bool  # post is the model's (an update, a rejected measurement, a prediction alone)


def rts_smoothed(steps: list[_Step | None]) -> float:
    """The value of the first step's state given the later ones: Rauch-Tung-Striebel, backwards.

    For the constant-velocity model x_{m+1} = F x_m + w (F = [[1, dt], [0, 1]]) with the
    filter's posteriors (x_m, P_m) and predictions (x^-_{m+1}, P^-_{m+1}),

        x^s_m = x_m + C_m (x^s_{m+1} - x^-_{m+1}),   C_m = P_m F^T (P^-_{m+1})^-1,

    from x^s_n = x_n at the newest step the chain reaches without a break (a step without a
    prior or whose state is not the model's). H. E. Rauch, F. Tung, C. T. Striebel, AIAA J. 3 (8), 1965.
    """
    end = 0
    while (steps[0].modelled and end + 1 < len(steps) and (nxt := steps[end + 1]) is not None
           and nxt.prior is not None and nxt.modelled):
        end += 1
    xs = np.array(steps[end].post[0])
    for m in range(end - 1, -1, -1):
        (x_pred, (a, b, c, d)), dt = steps[m + 1].prior, steps[m + 1].dt
        p00, p01, p10, p11 = steps[m].post[1]
        pf = np.array([[p00 + p01 * dt, p01], [p10 + p11 * dt, p11]])  # P_m F^T
        inv = np.array([[d, -b], [-c, a]]) / (a * d - b * c)
        xs = np.array(steps[m].post[0]) + pf @ inv @ (xs - np.array(x_pred))
    return float(xs[0])



def smoothed_similarity(frames: list[Unfinished]) -> np.ndarray | None:
    """The oldest frame's similarity (log s, theta, tx, ty) with its scale and rotation smoothed over the
    frames held after it (None: the frame has no similarity, its displacements are final)."""
    oldest = frames[0]
    if oldest.x is None:
        return None
    x = oldest.x.copy()
    for k, step in enumerate(oldest.steps):
        if step is not None:  # the smoother's change to the filter's value (x holds the recovery blend too)
            x[k] += rts_smoothed([f.steps[k] if f.steps else None for f in frames]) - step.post[0][0]
    return x
