"""Correction of identified frequencies for the conditions of an inspection: temperature, blade azimuth.

A blade's frequencies move with the air temperature (the laminate's modulus) and, parked,
with its azimuth (gravity along the blade stiffens it hanging down and softens it pointing
up). Over the blade's history each mode is fitted linearly on these conditions; a frequency
is then compared as it would be at the reference's conditions (:class:`ConditionFit`).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from bladevib_ros.fleet.alarms import MATCH_REL, ModeEstimate, nearest, reference_modes

#: the least range of a condition over the history for its slope to be fitted (°C, and cos of the azimuth)
MIN_SPREAD = {"temperature_c": 5.0, "cos_azimuth": 0.5}
#: degrees of freedom left after the fit: below, the residual scatter would be no estimate of the noise
MIN_DOF = 2

History = Sequence[tuple[Sequence[ModeEstimate], dict[str, float]]]


def conditions_of(inspection: dict) -> dict[str, float]:
    """The recorded conditions of a fleet.json inspection as regressors: ``temperature_c`` (°C) and
    ``cos_azimuth`` = cos(blade_azimuth_deg) (+1 pointing up, −1 hanging down: gravity's share along the
    blade); a condition not recorded is absent."""
    x = {}
    if inspection.get("temperature_c") is not None:
        x["temperature_c"] = float(inspection["temperature_c"])
    if inspection.get("blade_azimuth_deg") is not None:
        x["cos_azimuth"] = math.cos(math.radians(float(inspection["blade_azimuth_deg"])))
    return x


@dataclass(frozen=True)
class ConditionFit:
    """One mode of one blade: ``f = f̄ + bᵀ(x − x̄)`` over the blade's history, by weighted least squares.

    With the history's ``n`` inspections (frequency ``f_i`` ± ``σ_i``, conditions ``x_i``),
    design rows ``X_i = [1, (x_i − x̄)ᵀ]`` and weights ``W = diag(1/σ_i²)``::

        β = [f̄, b] = (XᵀWX)⁻¹ XᵀW f,     C = (XᵀWX)⁻¹ · max(1, χ²/(n − p − 1)),   χ² = Σ (f_i − X_i β)²/σ_i²

    (``C`` scaled by the reduced χ² when the scatter exceeds the stated σ, the Birge ratio.)
    A frequency ``f`` ± ``σ`` measured at conditions ``x`` is, at the reference's ``x_ref``::

        f_c = f − bᵀ(x − x_ref),     σ_c² = σ² + (x − x_ref)ᵀ C_b (x − x_ref)

    ``C_b`` the slopes' block of ``C``. The reference inspection is part of the history, so
    its error and ``b``'s are slightly correlated; the σ_c above leaves that out.
    """

    names: tuple[str, ...]
    frequency_hz: float  # f̄: the mode at the history's mean conditions x̄
    slope_hz: tuple[float, ...]  # b: Hz per unit of each condition (Hz/°C, Hz per unit of cos azimuth)
    slope_cov: tuple[tuple[float, ...], ...]  # C_b
    n: int

    def correct(self, mode: ModeEstimate, x: dict[str, float], x_ref: dict[str, float]) -> ModeEstimate:
        """``mode`` (measured at ``x``) at the conditions ``x_ref``; unchanged when either lacks one."""
        if not all(n in x and n in x_ref for n in self.names):
            return mode
        d = np.array([x[n] - x_ref[n] for n in self.names])
        shift_hz = float(np.dot(self.slope_hz, d))
        var = mode.std_hz ** 2 + float(d @ np.array(self.slope_cov) @ d)
        return replace(mode, frequency_hz=mode.frequency_hz - shift_hz, std_hz=math.sqrt(var),
                       raw=mode.raw or mode, corrected_for=self.names)

    def to_dict(self) -> dict:
        std = np.sqrt(np.diag(self.slope_cov))
        return {"frequency_hz": round(self.frequency_hz, 6), "inspections": self.n,
                "slopes": {n: {"hz_per_unit": round(b, 6), "std": round(float(s), 6), "pct_per_unit":
                               round(100 * b / self.frequency_hz, 4)}
                           for n, b, s in zip(self.names, self.slope_hz, std)}}


def fit_mode(history: History, f_ref_hz: float, names: Sequence[str]) -> ConditionFit | None:
    """The fit of the mode near ``f_ref_hz`` on the conditions ``names`` that the history spans
    (``MIN_SPREAD``); None when none does, when fewer than ``p + 1 + MIN_DOF`` inspections have the
    mode, or when the conditions are collinear (their effects cannot be told apart)."""
    points = [(m, x) for modes, x in history if all(n in x for n in names)
              and (m := nearest(f_ref_hz, modes)) is not None]
    used = tuple(n for n in names if points and
                 max(x[n] for _, x in points) - min(x[n] for _, x in points) >= MIN_SPREAD[n])
    p = len(used)
    if not used or len(points) < p + 1 + MIN_DOF:
        return None
    f = np.array([m.frequency_hz for m, _ in points])
    w = 1.0 / np.array([m.std_hz for m, _ in points]) ** 2
    x = np.array([[xi[n] for n in used] for _, xi in points])
    design = np.column_stack([np.ones(len(f)), x - x.mean(axis=0)])
    normal = design.T @ (w[:, None] * design)
    if np.linalg.cond(normal) > 1e12:  # conditions that moved together (cold days always at one azimuth)
        return None
    beta = np.linalg.solve(normal, design.T @ (w * f))
    chi2 = float(np.sum(w * (f - design @ beta) ** 2))
    cov = np.linalg.inv(normal) * max(1.0, chi2 / (len(f) - p - 1))
    return ConditionFit(used, float(beta[0]), tuple(map(float, beta[1:])),
                        tuple(tuple(map(float, row)) for row in cov[1:, 1:]), len(f))


def fit_blade(history: History, names: Sequence[str]) -> list[ConditionFit]:
    """A fit for each mode of the history (modes merged across inspections as sisters' are)."""
    if not names:
        return []
    refs = reference_modes({k: modes for k, (modes, _) in enumerate(history)})
    return [fit for f in refs if (fit := fit_mode(history, f, names)) is not None]


def correct_modes(modes: Sequence[ModeEstimate], fits: Sequence[ConditionFit], x: dict[str, float],
                  x_ref: dict[str, float]) -> list[ModeEstimate]:
    """Each of ``modes`` at ``x_ref`` by the fit of its mode (within ``MATCH_REL``); the others as measured."""
    if not fits:
        return list(modes)
    out = []
    for m in modes:
        fit = min((f for f in fits if abs(f.frequency_hz - m.frequency_hz) <= MATCH_REL * f.frequency_hz),
                  key=lambda f: abs(f.frequency_hz - m.frequency_hz), default=None)
        out.append(m if fit is None else fit.correct(m, x, x_ref))
    return out
