"""Agreement between a measured and a true signal (the study's error figures).

RMSE, Pearson's correlation coefficient ρ and the coefficient of
determination R² as in Tian et al.'s comparison against the laser sensor,
plus the relative natural-frequency error |f - f_true| / f_true.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Agreement:
    rmse: float
    rho: float
    r2: float
    n: int  # samples compared (both finite)
    peak_measured: float  # max |x|
    peak_true: float


def agreement(measured: np.ndarray, truth: np.ndarray) -> Agreement:
    """RMSE = sqrt(mean((x - y)²)), ρ = cov(x, y) / (σx σy), R² = 1 - SS_res / SS_tot.

    Samples where either signal is NaN are left out (untracked frames), so the
    figures describe only what was actually measured; ``n`` says how much.
    """
    x, y = np.asarray(measured, float), np.asarray(truth, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3:
        nan = float("nan")
        return Agreement(nan, nan, nan, int(x.size), nan, nan)
    resid = x - y
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    sx, sy = x.std(), y.std()
    rho = float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy)) if sx > 0 and sy > 0 else float("nan")
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else float("nan")
    return Agreement(float(np.sqrt(np.mean(resid**2))), rho, r2, int(x.size),
                     float(np.max(np.abs(x))), float(np.max(np.abs(y))))


def match_stamps(truth_t_s: np.ndarray, t_s: np.ndarray, tol_s: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Index of the truth row of each stamp and whether it is the same instant (within ``tol_s``).

    Unix stamps in float64 seconds carry ~2.4e-7 s of rounding, so the truth row
    of an image can read one ulp before or after the image's own stamp: the search
    starts ``tol_s`` early instead of at the stamp, which would skip such a row for
    the next one (a frame period later) and drop the frame from the figures.
    The truth's rows need not be in time order; the index is meaningful only where
    matched (an empty truth matches nothing).
    """
    t_s = np.asarray(t_s, float)
    if len(truth_t_s) == 0:
        return np.zeros(t_s.shape, np.intp), np.zeros(t_s.shape, bool)
    order = np.argsort(truth_t_s, kind="stable")
    pos = np.clip(np.searchsorted(truth_t_s[order], t_s - tol_s), 0, len(order) - 1)
    idx = order[pos]
    return idx, np.abs(truth_t_s[idx] - t_s) <= tol_s


def match_frequencies(measured_hz: list[float], true_hz: list[float], max_rel_error: float = 0.1) -> list[tuple[float, float | None, float | None]]:
    """Pair each true frequency with the nearest identified one.

    Returns (f_true, f_measured or None, relative error or None); a true mode
    with no identified frequency within ``max_rel_error`` counts as missed.
    """
    out = []
    for f_true in true_hz:
        if not measured_hz:
            out.append((f_true, None, None))
            continue
        f = min(measured_hz, key=lambda m: abs(m - f_true))
        rel = abs(f - f_true) / f_true
        out.append((f_true, f, rel) if rel <= max_rel_error else (f_true, None, None))
    return out
