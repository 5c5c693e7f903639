"""Blade bending: cantilever Euler-Bernoulli mode shapes and modal responses.

The in-plane deflection is the modal superposition ``u(s, t) = Σ_k q_k(t) φ_k(s / L)`` with
the clamped-free beam shapes [1]_ (:func:`cantilever_shape`, tip = 1). Each modal
coordinate is a viscously damped oscillator ``q'' + 2 ζ ω q' + ω² q = f(t)``: a free decay
and/or the stationary response to white-noise forcing, integrated exactly
(:class:`ModalResponse`), so the scene's ``frequency_hz`` and ``damping_ratio`` are the true
modal parameters the identification must recover. Deflection in mm (tip), time in s.

.. [1] S. S. Rao, *Vibration of Continuous Systems*, Wiley 2007, sec. 11.5.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.linalg import expm
from scipy.signal import lfilter

BETA_L = (1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349)


def cantilever_shape(order: int, xi: np.ndarray) -> np.ndarray:
    """Clamped-free Euler-Bernoulli mode ``order`` (1-based) at ``xi = s/L``, 1 at the tip.

    ::

        φ_k(ξ) = (cosh β_k ξ − cos β_k ξ − σ_k (sinh β_k ξ − sin β_k ξ)) / (2 (−1)^(k+1)),
        σ_k = (cosh β_k + cos β_k) / (sinh β_k + sin β_k),

    normalised to 1 at the tip (``β_k L`` = 1.8751, 4.6941, 7.8548, 10.9955).
    """
    b = BETA_L[order - 1]
    sigma = (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))
    xi = np.asarray(xi, float)
    raw = np.cosh(b * xi) - np.cos(b * xi) - sigma * (np.sinh(b * xi) - np.sin(b * xi))
    tip = np.cosh(b) - np.cos(b) - sigma * (np.sinh(b) - np.sin(b))
    return raw / tip


def _ambient_response(freq_hz: float, zeta: float, duration_s: float, rng: np.random.Generator,
                      grid_hz: float = 2000.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit-RMS stationary white-noise response of one mode on a uniform grid from -1 s."""
    w = 2 * np.pi * freq_hz
    dt = 1.0 / grid_hz
    a = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    # exact ZOH discretisation: [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)
    big = np.zeros((3, 3))
    big[:2, :2], big[1, 2] = a, 1.0
    e = expm(big * dt)
    ad, bd = e[:2, :2], e[:2, 2]
    # q_{n+1} as an ARMA filter of the force: the transfer function c (zI - Ad)^-1 Bd
    den = np.array([1.0, -np.trace(ad), np.linalg.det(ad)])
    num = np.array([0.0, bd[0], ad[0, 1] * bd[1] - ad[1, 1] * bd[0]])
    settle_s = 8.0 / (zeta * w)  # transient decays by e^-8 before the record
    n_settle = int(settle_s * grid_hz)
    n = int((duration_s + 2.0) * grid_hz) + 1
    q = lfilter(num, den, rng.standard_normal(n_settle + n))[n_settle:]
    t = -1.0 + np.arange(n) * dt
    return t, q / np.std(q)


class ModalResponse:
    """Modal coordinates ``q_k(t)`` (tip mm) of a scene's modes, evaluable at any time.

    A free decay from a static tip deflection released at ``release_s`` with zero velocity::

        q(τ) = A e^(−ζωτ) (cos ω_d τ + ζ / √(1 − ζ²) sin ω_d τ),

    and/or the stationary response to white-noise forcing (ambient excitation), integrated
    exactly for a zero-order-hold force on a 2 kHz grid.
    """

    def __init__(self, modes: list[dict], excitation: dict, duration_s: float, rng: np.random.Generator):
        self.modes = modes
        self.release_s = float(excitation["release_s"])
        self.free = bool(excitation["free_decay"])
        self._ambient = []
        for m in modes:
            rms = float(m.get("ambient_rms_mm", 0.0)) if excitation["ambient"] else 0.0
            if rms > 0:
                t, q = _ambient_response(m["frequency_hz"], m["damping_ratio"], duration_s, rng)
                self._ambient.append(make_interp_spline(t, rms * q, k=5))
            else:
                self._ambient.append(None)

    def q_mm(self, t_s: np.ndarray) -> np.ndarray:
        """[len(t), n_modes] tip deflection of each mode, mm, at session times ``t_s``."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        out = np.zeros((t_s.size, len(self.modes)))
        tau = np.maximum(t_s - self.release_s, 0.0)
        for k, m in enumerate(self.modes):
            if self.free and m.get("free_mm", 0.0):
                w, z = 2 * np.pi * m["frequency_hz"], m["damping_ratio"]
                wd = w * np.sqrt(1 - z * z)
                out[:, k] = m["free_mm"] * np.exp(-z * w * tau) * (np.cos(wd * tau) + z / np.sqrt(1 - z * z) * np.sin(wd * tau))
            if self._ambient[k] is not None:
                out[:, k] += self._ambient[k](t_s)
        return out

    def shapes(self, xi: np.ndarray) -> np.ndarray:
        """[len(xi), n_modes] mode shapes at relative spans ``xi``."""
        xi = np.atleast_1d(np.asarray(xi, float))
        return np.stack([np.interp(xi, m["shape_xi"], m["shape_phi"]) if "shape_xi" in m  # tabulated: sim.damage
                         else cantilever_shape(int(m.get("order", k + 1)), xi) for k, m in enumerate(self.modes)], axis=1)

    def deflection_mm(self, t_s: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """[len(t), len(xi)] deflection u(s, t) in mm."""
        return self.q_mm(t_s) @ self.shapes(xi).T
