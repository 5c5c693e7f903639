"""Per-pixel reliability of a point's first-frame template, learnt from its residuals in valid frames.

With ``r_t`` the normalised residual ``Ĩ − T̃`` at the refined position of frame ``t``, the running mean
square ``v ← (1 − α) v + α r_t²`` and the reliability ``ρ = 1 / (1 + v / v₀)``: pixels that keep matching
(the object) keep ρ ≈ 1, pixels that stop matching (a background seen beside the object's border, which
moves with parallax or is covered and uncovered) fall towards 0 and stop pulling the fit.
"""
from __future__ import annotations

import numpy as np


class PixelReliability:
    """Running residual energy of one template and the weights it implies."""

    def __init__(self, shape_hw: tuple[int, int], rate: float = 0.05, v0: float = 0.05, tolerance: float = 0.1):
        """``tolerance``: :meth:`changed` once some weight differs from the ones in use by more than this."""
        self.rate, self.v0, self.tolerance = rate, v0, tolerance
        self.energy = np.zeros(shape_hw)
        self.in_use = np.ones(shape_hw)

    def update(self, residual: np.ndarray) -> None:
        self.energy += self.rate * (np.square(residual) - self.energy)

    def weights(self) -> np.ndarray:
        return 1.0 / (1.0 + self.energy / self.v0)

    def changed(self) -> bool:
        """True (and the current weights taken as in use) when they moved beyond the tolerance."""
        w = self.weights()
        if np.max(np.abs(w - self.in_use)) <= self.tolerance:
            return False
        self.in_use = w
        return True
