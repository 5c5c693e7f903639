"""Irregular time stamps -> a uniform grid, with an honest account of what was filled.

Welch and SSI-cov need a uniform grid: samples are interpolated by a cubic spline
through the true stamps (s) onto ``t0 + k / fs`` (``fs`` in Hz, from the stamps). A grid
sample is interpolated only when both neighbouring valid samples of its channel lie
within ``max_gap_periods`` periods; longer gaps stay NaN. The fraction of cells filled
across a missing frame is reported. A cubic spline's error at f grows as (f/fs)⁴,
against (f/fs)² for linear interpolation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline

from bladevib_ros.errors import InputError


class SamplingError(InputError):
    """Time stamps that cannot be put on a grid (too few, not increasing)."""


@dataclass
class SamplingReport:
    """What the resampling did, for modal.json and diagnostics."""

    fs_hz: float
    n_input: int  # rows received
    n_grid: int  # uniform samples produced
    n_dropped_frames: int  # grid slots with no input frame nearby (estimated drops)
    jitter_rms_s: float  # RMS deviation of the stamps from the fitted uniform grid
    missing_fraction: float  # fraction of grid cells (all channels) left NaN
    interpolated_fraction: float  # fraction of grid cells bridged across a missing input
    gaps_s: list[tuple[float, float]] = field(default_factory=list)  # (start, end) with no valid data on any channel

    def to_dict(self) -> dict:
        return {"fs_hz": self.fs_hz, "n_input": self.n_input, "n_grid": self.n_grid,
                "n_dropped_frames": self.n_dropped_frames, "jitter_rms_s": self.jitter_rms_s,
                "missing_fraction": self.missing_fraction, "interpolated_fraction": self.interpolated_fraction,
                "gaps_s": [list(g) for g in self.gaps_s]}


@dataclass
class Uniform:
    t0_s: float
    fs_hz: float
    Y: np.ndarray  # [n_grid, m], NaN where a gap was too long to bridge
    report: SamplingReport


def fit_grid(t_s: np.ndarray) -> tuple[float, float, np.ndarray]:
    """The uniform grid the stamps were meant to be on: (t0, period, slot index of each stamp).

    Each stamp is assigned to its nearest slot and the line ``t = t0 + slot·T``
    is fitted by least squares, over a prefix that grows fourfold per step, so
    the period estimate is always good enough for the next, longer stretch
    (a slot assignment over the whole record from a median interval drifts by
    whole periods when the stamps jitter). Drops are slots without a stamp.
    """
    t = np.asarray(t_s, float)
    dt = np.diff(t)
    dt = dt[dt > 0]
    if dt.size == 0:
        raise SamplingError("need at least two distinct time stamps")
    T = float(np.median(dt))
    T = float(np.median(dt[dt < 1.5 * T]))  # intervals spanning a drop would bias the median up
    t0 = float(t[0])
    L = 4
    while True:
        L = min(4 * L, t.size)
        slot = np.rint((t[:L] - t0) / T)
        if np.unique(slot).size >= 2:
            T, t0 = (float(v) for v in np.polyfit(slot, t[:L], 1))
        if L == t.size:
            break
    return t0, T, np.rint((t - t0) / T).astype(int)


def to_uniform(t_s: np.ndarray, Y: np.ndarray, fs_hz: float | None = None, max_gap_periods: float = 3.0,
               cubic: bool = True) -> Uniform:
    """Resample ``Y[n, m]`` (NaN = missing) at stamps ``t_s`` onto a uniform grid.

    ``max_gap_periods``: a channel is interpolated across at most this many
    nominal sample periods between two valid samples; wider gaps become NaN.
    ``cubic=False``: linear interpolation (cheaper; for residuals and noise).
    """
    t = np.asarray(t_s, float)
    Y = np.asarray(Y, float).reshape(len(t), -1)
    if t.size < 4:
        raise SamplingError(f"need at least 4 samples, got {t.size}")
    if np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, Y = t[order], Y[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # duplicate stamps: keep the first
    t, Y = t[keep], Y[keep]
    g0, period, slot = fit_grid(t)
    fs = float(fs_hz) if fs_hz else 1.0 / period
    dt = 1.0 / fs
    n = int(np.floor((t[-1] - t[0]) * fs + 1e-6)) + 1
    grid = t[0] + np.arange(n) * dt
    # Which grid slot each input frame belongs to: slots never filled are the drops;
    # the jitter is the residual of the stamps about the fitted uniform line.
    jitter = float(np.sqrt(np.mean((t - (g0 + slot * period)) ** 2)))
    slot = slot - slot[0]
    n_dropped = int(n - np.unique(slot[(slot >= 0) & (slot < n)]).size)
    max_gap = max_gap_periods * dt
    out = np.full((n, Y.shape[1]), np.nan)
    bridged = np.zeros((n, Y.shape[1]), bool)
    for j in range(Y.shape[1]):
        ok = np.isfinite(Y[:, j])
        tj, yj = t[ok], Y[ok, j]
        if tj.size < 2:
            continue
        k = np.clip(np.searchsorted(tj, grid, side="right"), 1, tj.size - 1)
        lo, hi = tj[k - 1], tj[k]
        inside = (grid >= tj[0]) & (grid <= tj[-1]) & (hi - lo <= max_gap + 1e-9)
        if cubic and tj.size >= 4:
            out[inside, j] = make_interp_spline(tj, yj, k=3)(grid[inside])
        else:
            out[inside, j] = np.interp(grid[inside], tj, yj)
        # A bridged cell: its neighbours are further apart than ~1.5 periods (a frame is missing).
        bridged[:, j] = inside & (hi - lo > 1.5 * dt)
    any_valid = np.any(np.isfinite(out), axis=1)
    gaps = _runs(~any_valid, grid, dt)
    report = SamplingReport(fs_hz=fs, n_input=len(t_s), n_grid=n, n_dropped_frames=n_dropped,
                            jitter_rms_s=jitter, missing_fraction=float(np.mean(~np.isfinite(out))),
                            interpolated_fraction=float(np.mean(bridged)), gaps_s=gaps)
    return Uniform(float(t[0]), fs, out, report)


def _runs(mask: np.ndarray, grid: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """(start, end) times of the runs of True in ``mask``."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(grid[s]), float(grid[e] + dt)) for s, e in zip(starts, ends)]
