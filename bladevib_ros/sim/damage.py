"""A damaged blade: local stiffness loss at a span position → lower frequencies, changed shapes;
and a blade at another air temperature (:func:`at_temperature`).

The simulator's clamped-free Euler-Bernoulli beam (:mod:`bladevib_ros.sim.dynamics`)
with its bending stiffness reduced by ``stiffness_loss`` over ``[span_frac ± length_frac/2]``
of the span, solved by Hermite cubic finite elements [1]_ (:func:`beam_modes`). A scene's
mode keeps its healthy ``frequency_hz`` scaled by ``ω_k(damaged) / ω_k(healthy)`` and gets
the damaged shape tabulated on the span (:func:`damaged_scene`). Rayleigh's quotient,
``δω²/ω² ≈ -d ∫_damage EI φ''² / ∫ EI φ''²``: damage near the root lowers mode 1 most.

.. [1] M. Petyt, *Introduction to Finite Element Vibration Analysis*, 2nd ed., CUP 2010, sec. 3.6.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import brentq

N_ELEMENTS = 120
SHAPE_POINTS = 61
#: fraction of a glass/epoxy laminate's modulus lost per °C, well below its glass transition
MODULUS_PER_C = 0.001
REFERENCE_C = 10.0  # air temperature at which a scene's frequencies hold


@dataclass(frozen=True)
class Damage:
    span_frac: float = 0.2  # centre of the damaged zone, fraction of the span from the root
    stiffness_loss: float = 0.1  # fraction of EI lost there (0..1)
    length_frac: float = 0.05  # length of the zone, fraction of the span


def _matrices(ei: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global K, M of a unit-length, unit-mass cantilever with per-element stiffness ``ei`` (root clamped)."""
    n = len(ei)
    h = 1.0 / n
    k0 = np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                   [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]) / h ** 3
    m0 = np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                   [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]) * h / 420
    size = 2 * (n + 1)
    K, M = np.zeros((size, size)), np.zeros((size, size))
    for e in range(n):
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += ei[e] * k0
        M[sl, sl] += m0
    return K[2:, 2:], M[2:, 2:]  # clamped root: no deflection, no rotation


def _stiffness(damage: Damage | None, n: int = N_ELEMENTS) -> np.ndarray:
    ei = np.ones(n)
    if damage is not None:
        centres = (np.arange(n) + 0.5) / n
        ei[np.abs(centres - damage.span_frac) <= damage.length_frac / 2] *= 1.0 - damage.stiffness_loss
    return ei


def beam_modes(damage: Damage | None, n_modes: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ω of the first ``n_modes`` modes (unit beam), node positions ξ, shapes [n_nodes, n_modes] with tip = 1).

    Element stiffness and mass matrices (element length h), solved as ``K φ = ω² M φ``::

        K_e = EI_e / h³ [[ 12,   6h, -12,   6h ],      M_e = ρA h / 420 [[ 156,   22h,   54,  -13h ],
                         [ 6h,  4h², -6h,  2h² ],                        [ 22h,   4h²,  13h,  -3h² ],
                         [-12,  -6h,  12,  -6h ],                        [  54,   13h,  156,  -22h ],
                         [ 6h,  2h², -6h,  4h² ]]                        [-13h,  -3h², -22h,   4h² ]]
    """
    ei = _stiffness(damage)
    K, M = _matrices(ei)
    w2, vec = eigh(K, M, subset_by_index=[0, n_modes - 1])
    xi = np.linspace(0.0, 1.0, len(ei) + 1)
    shapes = np.vstack([np.zeros(n_modes), vec[0::2]])  # deflection DOFs; the root's is 0
    return np.sqrt(w2), xi, shapes / shapes[-1]


def frequency_ratios(damage: Damage, n_modes: int = 4) -> np.ndarray:
    """ω_k(damaged) / ω_k(healthy) for k = 1..n_modes."""
    return beam_modes(damage, n_modes)[0] / beam_modes(None, n_modes)[0]


def stiffness_loss_for_drop(drop_pct: float, span_frac: float = 0.2, length_frac: float = 0.05, order: int = 1) -> float:
    """The stiffness loss at ``span_frac`` that lowers mode ``order``'s frequency by ``drop_pct`` %."""
    def excess(loss: float) -> float:
        return 1 - frequency_ratios(Damage(span_frac, loss, length_frac), order)[order - 1] - drop_pct / 100
    if excess(0.99) < 0:
        raise ValueError(f"no stiffness loss over {length_frac:g} of the span at {span_frac:g} lowers mode {order} "
                         f"by {drop_pct:g} %")
    return float(brentq(excess, 0.0, 0.99, xtol=1e-6))


def damaged_scene(scene: dict, damage: Damage) -> dict:
    """``scene`` (a full scene, :func:`~bladevib_ros.sim.scene.load_scene`) with the damaged blade's modes.

    Mode of cantilever ``order`` k: healthy ``frequency_hz`` × ``ω_k(damaged) / ω_k(healthy)``
    (both from the same mesh, so the discretisation error cancels), shape tabulated as
    ``shape_xi`` / ``shape_phi`` (tip = 1), which :class:`~bladevib_ros.sim.dynamics.ModalResponse`
    uses instead of the analytic one.
    """
    out = copy.deepcopy(scene)
    ratios = frequency_ratios(damage)
    _, xi, shapes = beam_modes(damage)
    grid = np.linspace(0.0, 1.0, SHAPE_POINTS)
    for k, mode in enumerate(out["modes"]):
        order = int(mode.get("order", k + 1))
        mode["frequency_hz"] = round(float(mode["frequency_hz"]) * float(ratios[order - 1]), 9)
        mode["shape_xi"] = [round(float(x), 6) for x in grid]
        mode["shape_phi"] = [round(float(v), 6) for v in np.interp(grid, xi, shapes[:, order - 1])]
    return out


def at_temperature(scene: dict, temperature_c: float, modulus_per_c: float = MODULUS_PER_C,
                   reference_c: float = REFERENCE_C) -> dict:
    """``scene`` at air temperature ``temperature_c``: the whole blade's modulus
    ``E(T) = E(T_ref) (1 − α (T − T_ref))``, so every frequency scales by ``√(1 − α (T − T_ref))``
    (ω ∝ √EI) and the shapes stay (a uniform change of EI leaves ``K φ = ω² M φ``'s vectors)."""
    scale = 1.0 - modulus_per_c * (temperature_c - reference_c)
    if scale <= 0:
        raise ValueError(f"{temperature_c:g} °C: no modulus left at {modulus_per_c:g} per °C")
    out = copy.deepcopy(scene)
    for mode in out["modes"]:
        mode["frequency_hz"] = round(float(mode["frequency_hz"]) * float(np.sqrt(scale)), 9)
    return out
