"""Modal identification benchmark: signals with known truth, generated here.

Truth model: a cantilever (Euler–Bernoulli) with ``m`` points along the span,
modes ``φ_k(x) = cosh βx − cos βx − s_k (sinh βx − sin βx)``, frequencies in
the ratio ``(β_k L)²`` (1 : 6.27 : 17.55), observed at camera-like stamps
(nominal rate, optional jitter and dropped frames) with white measurement noise.

- free decay: exact damped sinusoids, per-mode amplitude set so that the mode's
  energy over the window is ``snr_db`` above the noise energy;
- ambient: each mode a ZOH-discretised oscillator driven by white noise at a
  fine rate (20× the camera), sampled at the stamps;
- single damped sinusoid in white noise, compared with its Cramér–Rao bound.

Run ``python -m bladevib_ros.bench.modal [--quick]``; writes docs/bench/modal.md.
"""
from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import cont2discrete, lfilter

BETA_L = np.array([1.875104, 4.694091, 7.854757, 10.995541])


@dataclass
class Truth:
    freq_hz: np.ndarray  # [K] natural frequencies
    damping: np.ndarray  # [K]
    shapes: np.ndarray  # [K, m] real, max abs 1
    channels: list[str]


def cantilever(n_points: int = 5, f1_hz: float = 0.8, damping=(0.01, 0.01, 0.01)) -> Truth:
    """First ``len(damping)`` bending modes of a cantilever seen at ``n_points`` evenly along the span."""
    K = len(damping)
    x = np.linspace(1.0 / n_points, 1.0, n_points)
    shapes = []
    for bl in BETA_L[:K]:
        s = (np.cosh(bl) + np.cos(bl)) / (np.sinh(bl) + np.sin(bl))
        phi = np.cosh(bl * x) - np.cos(bl * x) - s * (np.sinh(bl * x) - np.sin(bl * x))
        shapes.append(phi / phi[np.argmax(np.abs(phi))])
    freq = f1_hz * (BETA_L[:K] / BETA_L[0]) ** 2
    return Truth(freq, np.asarray(damping, float), np.array(shapes), [f"P{i + 1}" for i in range(n_points)])


def stamps(duration_s: float, fs_hz: float, rng: np.random.Generator, jitter_s: float = 0.0,
           drop_fraction: float = 0.0, quantum_s: float | None = None) -> np.ndarray:
    """Camera stamps: nominal grid + Gaussian jitter, a fraction of frames dropped at random."""
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz + (rng.normal(0, jitter_s, n) if jitter_s else 0.0)
    if drop_fraction:
        t = t[rng.random(n) >= drop_fraction]
    if quantum_s:
        t = np.round(t / quantum_s) * quantum_s
    return np.unique(t)


def free_decay(truth: Truth, t_s: np.ndarray, snr_db: float | np.ndarray, noise_std: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Free decay at stamps ``t_s``; returns (Y with noise, per-mode SNR in dB actually realised)."""
    K, m = truth.shapes.shape
    snr = np.broadcast_to(np.asarray(snr_db, float), (K,))
    Y = np.zeros((t_s.size, m))
    realised = np.empty(K)
    for k in range(K):
        wn = 2 * np.pi * truth.freq_hz[k]
        z = truth.damping[k]
        q = np.exp(-z * wn * t_s) * np.cos(wn * np.sqrt(1 - z * z) * t_s + rng.uniform(0, 2 * np.pi))
        contrib = np.outer(q, truth.shapes[k])
        energy_per_sample = np.mean(np.sum(contrib ** 2, axis=1))
        gain = np.sqrt(10 ** (snr[k] / 10) * m * noise_std ** 2 / energy_per_sample)
        Y += gain * contrib
        realised[k] = snr[k]
    return Y + rng.normal(0, noise_std, Y.shape), realised


def ambient(truth: Truth, t_s: np.ndarray, noise_std: float, rng: np.random.Generator,
            fine_factor: int = 20, modal_force=None) -> np.ndarray:
    """White-noise-excited modal response at stamps ``t_s`` (stamps snapped to the fine grid)."""
    K, m = truth.shapes.shape
    fs_nominal = 1.0 / np.median(np.diff(t_s))
    dt = 1.0 / (fs_nominal * fine_factor)
    idx = np.rint((t_s - t_s[0]) / dt).astype(int)
    n_fine = idx[-1] + 1
    warm = int(5.0 / (np.min(truth.damping * truth.freq_hz) * 2 * np.pi) / dt)  # ~5 time constants
    gains = np.ones(K) if modal_force is None else np.asarray(modal_force, float)
    Y = np.zeros((t_s.size, m))
    for k in range(K):
        wn = 2 * np.pi * truth.freq_hz[k]
        num, den, _ = cont2discrete(([1.0], [1.0, 2 * truth.damping[k] * wn, wn * wn]), dt, method="zoh")
        q = lfilter(num.ravel(), den, rng.normal(0, 1, n_fine + warm))[warm:]
        # Equal displacement variance per mode (a flat modal force would make mode 1 dominate ~ f⁻³).
        q *= gains[k] / np.std(q)
        Y += np.outer(q[idx], truth.shapes[k])
    return Y + rng.normal(0, noise_std, Y.shape)


def crb_damped_sinusoid(t_s: np.ndarray, amplitude: float, freq_hz: float, damping: float, phase: float,
                        noise_std: float) -> tuple[float, float]:
    """Cramér–Rao bound (std) of the natural frequency and damping ratio of one damped sinusoid
    ``y = A e^{-σt} cos(ω_d t + φ) + w``, w white Gaussian with ``noise_std``.

    Fisher information ``F = JᵀJ / σ_w²`` with J the Jacobian of the model in
    (A, φ, σ, ω_d) (Kay 1993, *Fundamentals of Statistical Signal Processing*
    I, §3.9); the bound on ``f = √(σ² + ω_d²)/2π`` and ``ζ = σ/√(σ² + ω_d²)``
    follows by the delta method ``∇gᵀ F⁻¹ ∇g``.
    """
    wn = 2 * np.pi * freq_hz
    s, wd = damping * wn, wn * np.sqrt(1 - damping ** 2)
    t = t_s - t_s[0]
    e = np.exp(-s * t)
    c, sn = np.cos(wd * t + phase), np.sin(wd * t + phase)
    J = np.column_stack([e * c, -amplitude * e * sn, -amplitude * t * e * c, -amplitude * t * e * sn])
    cov = np.linalg.inv(J.T @ J / noise_std ** 2)[2:, 2:]  # (σ, ω_d)
    gf = np.array([s, wd]) / (wn * 2 * np.pi)
    gz = np.array([wd ** 2, -s * wd]) / wn ** 3
    return float(np.sqrt(gf @ cov @ gf)), float(np.sqrt(gz @ cov @ gz))
