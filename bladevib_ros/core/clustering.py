"""Stable poles of a stabilisation diagram → modes, by hierarchical clustering.

As in automatic OMA (Magalhães, Cunha & Caetano 2009, MSSP 23:316; Neu et al. 2017,
MSSP 84:1): the stable poles (core/ssi.py ``stabilise``) are grouped by average-linkage
clustering on :func:`pole_distance`, cut at d = 1; a cluster is a mode when its poles
come from enough model orders (:func:`cluster_modes`). Frequencies in Hz, damping ratios.
"""
from __future__ import annotations

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage

from bladevib_ros.core.ssi import Poles, SsiMode, SsiParams

MAC_CLUSTER = 0.9  # shapes of one mode's poles agree at least this well (the MAC term's tolerance)


def mac_matrix(shapes: np.ndarray) -> np.ndarray:
    """MAC between every pair of rows of ``shapes[N, m]`` (complex)."""
    G = np.abs(shapes.conj() @ shapes.T) ** 2
    d = np.real(np.einsum("ij,ij->i", shapes.conj(), shapes))
    den = np.outer(d, d)
    return np.where(den > 0, G / np.where(den > 0, den, 1.0), 0.0)


def pole_distance(freq_hz: np.ndarray, damping: np.ndarray, shapes: np.ndarray, tol_freq: float) -> np.ndarray:
    """The square distance matrix d_ij between the poles:

    ::

        d_ij = |f_i − f_j| / (tol_f · max f) + (1 − MAC_ij) / (1 − mac_c) + ½ |ζ_i − ζ_j| / (max ζ + 0.01),

    each term 1 at its tolerance: close modes are told apart by frequency alone, or,
    a few per cent apart with different shapes, by the MAC term.
    """
    f, z = np.asarray(freq_hz, float), np.asarray(damping, float)
    fmax = np.maximum.outer(f, f)
    d = np.abs(np.subtract.outer(f, f)) / (tol_freq * fmax)
    d += (1 - mac_matrix(shapes)) / (1 - MAC_CLUSTER)
    d += 0.5 * np.abs(np.subtract.outer(z, z)) / (np.maximum.outer(np.abs(z), np.abs(z)) + 0.01)
    np.fill_diagonal(d, 0.0)
    return d


def _condensed(D: np.ndarray) -> np.ndarray:
    iu = np.triu_indices(D.shape[0], 1)
    return D[iu]


def _labels(D: np.ndarray, n_clusters: int | None = None) -> np.ndarray:
    if D.shape[0] == 1:
        return np.ones(1, int)
    Z = linkage(_condensed(D), method="average")
    if n_clusters:
        return fcluster(Z, n_clusters, criterion="maxclust")
    return fcluster(Z, 1.0, criterion="distance")


def _summarise(idx: np.ndarray, f: np.ndarray, z: np.ndarray, order: np.ndarray, shapes: np.ndarray) -> SsiMode:
    f_med = float(np.median(f[idx]))
    one = [min(idx[order[idx] == o], key=lambda j: abs(f[j] - f_med)) for o in np.unique(order[idx])]
    one = np.array(one)
    f_med, z_med = float(np.median(f[one])), float(np.median(z[one]))
    best = one[int(np.argmin(np.abs(f[one] - f_med)))]
    # A median damping <= 0 means "not determined by this record" (Au's c.o.v. says how badly).
    return SsiMode(f_med, max(z_med, 0.0), shapes[best], int(one.size), float(np.std(f[one])), float(np.std(z[one])))


def cluster_modes(poles: list[Poles], freq_min_hz: float, freq_max_hz: float,
                  p: SsiParams) -> tuple[list[SsiMode], list[dict]]:
    """Modes in [freq_min, freq_max] from the stable poles, and the rejected clusters ({frequency_hz, reason}).

    A cluster is a mode when its poles come from at least ``max(3, min_fraction × orders)``
    model orders; one pole per order (the nearest the cluster's median) enters its
    statistics: median frequency and damping, their standard deviations over the orders
    (the model-order scatter, a lower bound of the uncertainty), the shape of the pole
    nearest the median. A cluster that keeps two poles at most of its orders holds two
    modes and is split. Clusters stable at too few orders are rejected, with the reason.
    """
    rows = [(P.freq_hz[k], P.damping[k], P.order, P.shapes[k]) for P in poles for k in np.flatnonzero(P.stable)
            if 0.9 * freq_min_hz <= P.freq_hz[k] <= 1.1 * freq_max_hz]
    if not rows:
        return [], []
    f = np.array([r[0] for r in rows])
    z = np.array([r[1] for r in rows])
    order = np.array([r[2] for r in rows])
    shapes = np.array([r[3] for r in rows])
    D = pole_distance(f, z, shapes, p.cluster_tol_freq)
    labels = _labels(D)
    need = max(3, int(np.ceil(p.min_fraction * len(poles))))
    groups = [np.flatnonzero(labels == c) for c in np.unique(labels)]
    modes, rejected = [], []
    while groups:
        idx = groups.pop()
        n_orders = np.unique(order[idx]).size
        doubled = n_orders - np.unique(order[idx], return_counts=True)[1].tolist().count(1)
        if idx.size >= 4 and doubled >= max(need, n_orders / 2):
            sub = _labels(D[np.ix_(idx, idx)], 2)
            if np.unique(sub).size == 2:
                groups += [idx[sub == 1], idx[sub == 2]]
                continue
        sm = _summarise(idx, f, z, order, shapes)
        if not freq_min_hz <= sm.freq_hz <= freq_max_hz:
            continue
        if sm.n_poles >= need:
            modes.append(sm)
        elif sm.n_poles >= 2:
            rejected.append({"frequency_hz": sm.freq_hz,
                             "reason": f"stable at {sm.n_poles} of {len(poles)} model orders (< {need})"})
    return sorted(modes, key=lambda s: s.freq_hz), rejected
