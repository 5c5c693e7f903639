"""Per-frame confidence of a tracked point in 0..1 (0.5 = the validity threshold).

Two scores, each a linear ramp through 0.5 at its threshold: the peak-to-sidelobe ratio
``PSR`` (Bolme et al. CVPR 2010), absolute and relative to the point's running mean (as
the APCE test of Wang et al., CVPR 2017), and the NCC of the refined position with the
first-frame template. Confidence is the better of the two where the reference refinement
was tried, capped below 0.5 when the point is not valid: ``valid = confidence >= 0.5``.
"""
from __future__ import annotations

import numpy as np

VALID = 0.5


def ramp(value: float | np.ndarray, at_valid: float, at_full: float) -> float | np.ndarray:
    """``0.5 + 0.5 (value − at_valid) / (at_full − at_valid)``, clipped to 0..1 (NaN → 0)."""
    r = 0.5 + 0.5 * (np.asarray(value, float) - at_valid) / (at_full - at_valid)
    return np.nan_to_num(np.clip(r, 0.0, 1.0), nan=0.0)


def peak_confidence(psr: np.ndarray, psr_mean: np.ndarray, psr_valid: float, relative_valid: float) -> np.ndarray:
    """Confidence of correlation peaks: the lower of the absolute PSR ramp (0.5 at ``psr_valid``, 1 at 2.5 times
    it) and the ramp of ``psr / psr_mean`` (0.5 at ``relative_valid``, 1 at the mean)."""
    absolute = ramp(psr, psr_valid, 2.5 * psr_valid)
    relative = ramp(np.asarray(psr, float) / np.maximum(psr_mean, 1e-9), relative_valid, 1.0)
    return np.minimum(absolute, relative)


def learning_weight(conf: float, full_at: float = 0.75) -> float:
    """Factor on the model's learning rate: 0 at and below the validity threshold, 1 from ``full_at``."""
    return float(np.clip((conf - VALID) / (full_at - VALID), 0.0, 1.0))
