"""Multichannel vibration records with known modal truth, for the modal benchmarks and tests.

Modal models (:class:`ModalTruth`): an Euler–Bernoulli cantilever or free–free beam seen at
``m`` points (Blevins, *Formulas for Natural Frequency and Mode Shape*, table 8-1), a
5-channel frame with two modes 0.2 Hz apart (:data:`FRAME`). Records: camera-like stamps (:func:`stamps`), a free decay
(:func:`free_decay`), a response to white or coloured random forcing through ZOH
oscillators at a fine rate (:func:`ambient`, :func:`frame_record`), an impact at t = 0
(:func:`impact_record`). Frequencies in Hz, times in s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete, lfilter

from bladevib_ros.sim.dynamics import BETA_L, cantilever_shape

FREE_FREE_BETA_L = np.array([4.730041, 7.853205, 10.995608, 14.137165])


@dataclass
class ModalTruth:
    freq_hz: np.ndarray  # [K] natural frequencies
    damping: np.ndarray  # [K] damping ratios
    shapes: np.ndarray  # [K, m] real, max abs 1
    channels: list[str]


def cantilever(n_points: int = 5, f1_hz: float = 0.8, damping=(0.01, 0.01, 0.01)) -> ModalTruth:
    """First ``len(damping)`` bending modes of a cantilever seen at ``n_points`` evenly along the span
    (sim/dynamics.py shapes, tip = 1), frequencies in the ratio ``(β_k L)²``."""
    K = len(damping)
    x = np.linspace(1.0 / n_points, 1.0, n_points)
    beta_l = np.array(BETA_L[:K])
    return ModalTruth(f1_hz * (beta_l / beta_l[0]) ** 2, np.asarray(damping, float),
                      np.array([cantilever_shape(k + 1, x) for k in range(K)]), [f"P{i + 1}" for i in range(n_points)])


def free_free_beam(n_points: int, freq_hz, damping) -> ModalTruth:
    """Bending modes of a free–free beam (hung on soft supports, as for an impact test) seen at
    ``n_points`` evenly along it, at the frequencies given, max abs 1:
    ``φ = cosh βx + cos βx − s (sinh βx + sin βx)``, ``s = (cosh βL − cos βL) / (sinh βL − sin βL)``."""
    x = (np.arange(n_points) + 0.5) / n_points
    shapes = []
    for bl in FREE_FREE_BETA_L[:len(damping)]:
        s = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
        phi = np.cosh(bl * x) + np.cos(bl * x) - s * (np.sinh(bl * x) + np.sin(bl * x))
        shapes.append(phi / phi[np.argmax(np.abs(phi))])
    return ModalTruth(np.asarray(freq_hz, float), np.asarray(damping, float), np.array(shapes),
                      [f"p{i}" for i in range(n_points)])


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


def free_decay(truth: ModalTruth, t_s: np.ndarray, snr_db: float | np.ndarray, noise_std: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Free decay at stamps ``t_s``, each mode at its SNR (mode energy over noise energy across the
    record, all channels) with a random phase; returns (Y with white noise, per-mode SNR in dB)."""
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


def ambient(truth: ModalTruth, t_s: np.ndarray, noise_std: float, rng: np.random.Generator,
            fine_factor: int = 20, modal_force=None) -> np.ndarray:
    """White-noise-excited modal response at stamps ``t_s`` (stamps snapped to the fine grid), each
    mode's displacement scaled to the standard deviation ``modal_force[k]`` (1 by default: a flat
    modal force would make mode 1 dominate ~ f⁻³), plus white noise."""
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
        q *= gains[k] / np.std(q)
        Y += np.outer(q[idx], truth.shapes[k])
    return Y + rng.normal(0, noise_std, Y.shape)


@dataclass(frozen=True)
class SessionReplica:
    """A dev session's modal model simulated again: its length, rate and camera-like stamps."""

    truth: ModalTruth
    modal_rms_mm: np.ndarray  # [K] displacement standard deviation of each mode
    duration_s: float
    fps: float
    tracker_noise_mm: float  # white noise per channel (a tracker's)
    jitter_s: float = 0.0003
    drop_fraction: float = 0.004

    def record(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, Y[n, m] in mm): an independent realisation under white-noise forcing."""
        rng = np.random.default_rng(seed)
        t = stamps(self.duration_s, self.fps, rng, jitter_s=self.jitter_s, drop_fraction=self.drop_fraction)
        return t, ambient(self.truth, t, self.tracker_noise_mm, rng, modal_force=self.modal_rms_mm)


# The frame: 8 modes 1.2-9.7 Hz, the first two 0.2 Hz apart with orthogonal shapes. Channels x and y
# at level 1, x and y at level 2, x at a corner of level 2 (torsion moves it).
FRAME_FS_HZ = 50.0
FRAME = ModalTruth(
    np.array([1.20, 1.40, 2.62, 3.45, 4.02, 6.68, 7.62, 9.67]),
    np.array([0.012, 0.015, 0.010, 0.013, 0.016, 0.011, 0.014, 0.018]),
    np.array([
        [0.45, 0.00, 1.00, 0.00, 0.90],    # 1st bending along x
        [0.00, 0.45, 0.00, 1.00, 0.15],    # 1st bending along y, 0.2 Hz above
        [0.10, 0.05, 0.20, 0.10, 1.00],    # 1st torsion
        [1.00, 0.00, -0.55, 0.00, -0.35],  # 2nd bending along x
        [0.00, 1.00, 0.00, -0.55, 0.20],   # 2nd bending along y
        [0.15, 0.10, -0.25, -0.15, 1.00],  # 2nd torsion
        [1.00, 0.00, 0.70, 0.00, -0.80],   # 3rd bending along x
        [0.00, 1.00, 0.00, 0.75, -0.40],   # 3rd bending along y
    ]),
    ["x1", "y1", "x2", "y2", "c2"])


def frame_record(duration_s: float, seed: int, noise_fraction: float = 0.05,
                 fine_factor: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, acceleration[n, 5]) of :data:`FRAME` at :data:`FRAME_FS_HZ` under coloured ambient forcing.

    Five independent forces, white noise through a first-order 2 Hz low-pass, enter through
    the shapes; each mode a ZOH oscillator at ``fine_factor`` × the rate; output the acceleration
    ``q̈ = f − 2ζω q̇ − ω² q``; measurement noise pink plus white at ``noise_fraction`` of each
    channel's RMS.
    """
    rng = np.random.default_rng(seed)
    m = len(FRAME.channels)
    dt = 1.0 / (FRAME_FS_HZ * fine_factor)
    n = int(round(duration_s * FRAME_FS_HZ))
    warm = int(5.0 / (2 * np.pi * np.min(FRAME.damping * FRAME.freq_hz)) / dt)
    n_fine = n * fine_factor + warm
    a_lp = np.exp(-2 * np.pi * 2.0 * dt)
    F = lfilter([1 - a_lp], [1, -a_lp], rng.normal(0, 1, (n_fine, m)), axis=0)
    modal_force = F @ FRAME.shapes.T  # [n_fine, K]
    acc = np.zeros((n, m))
    for k, (f, z) in enumerate(zip(FRAME.freq_hz, FRAME.damping)):
        w = 2 * np.pi * f
        u = modal_force[:, k]
        disp, vel = (cont2discrete((num, [1.0, 2 * z * w, w * w]), dt, method="zoh")[:2] for num in ([1.0], [1.0, 0.0]))
        q = lfilter(disp[0].ravel(), disp[1], u)
        qd = lfilter(vel[0].ravel(), vel[1], u)
        qdd = u - 2 * z * w * qd - w * w * q
        acc += np.outer(qdd[warm::fine_factor][:n], FRAME.shapes[k])
    rms = acc.std(axis=0)
    pink = _pink(rng, n, m)
    noise = (pink / pink.std(axis=0) + rng.normal(0, 1, acc.shape)) / np.sqrt(2)
    return np.arange(n) / FRAME_FS_HZ, acc + noise_fraction * rms * noise


def _pink(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """1/f noise by shaping white noise in the frequency domain."""
    X = np.fft.rfft(rng.normal(0, 1, (n, m)), axis=0)
    f = np.fft.rfftfreq(n)
    f[0] = f[1]
    return np.fft.irfft(X / np.sqrt(f)[:, None], n, axis=0)


def impact_record(truth: ModalTruth, amplitude, fs_hz: float, duration_s: float, noise_std: float,
                  seed: int, common_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, Y[n, m]): an impact at t = 0, mode k ``amplitude[k] e^{-ζωt} sin(ω_d t) φ_k``, sampled
    at ``fs_hz``, plus noise of standard deviation ``noise_std`` per channel, a ``common_fraction``
    of its power shared by every channel (camera shake, lighting)."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    m = truth.shapes.shape[1]
    Y = np.zeros((n, m))
    for a, f, z, phi in zip(np.asarray(amplitude, float), truth.freq_hz, truth.damping, truth.shapes):
        wn = 2 * np.pi * f
        Y += np.outer(a * np.exp(-z * wn * t) * np.sin(wn * np.sqrt(1 - z * z) * t), phi)
    own = rng.normal(0, 1, (n, m)) * np.sqrt(1 - common_fraction)
    shared = rng.normal(0, 1, (n, 1)) * np.sqrt(common_fraction)
    return t, Y + noise_std * (own + shared)
