"""UAV hover drift: spectra measured on a real hover log and their synthesis.

Each of the six degrees of freedom (north, east, down in m; roll, pitch, yaw in degrees)
is a stationary Gaussian process with one-sided PSD ``S(f) = S_0 / (1 + (f / f_c)^p)``,
plus for the attitude a band-limited 0.5-2 Hz component (body jitter), fitted by Welch
periodogram [1]_ to a real ArduCopter hover log (:func:`fit_hover_log`) and stored in the
scene files. Synthesis by random-phase spectral representation [2]_ (:class:`HoverDrift`).

.. [1] P. D. Welch, IEEE Trans. Audio Electroacoust. 15(2), 70-73, 1967.
.. [2] M. Shinozuka, G. Deodatis, Appl. Mech. Rev. 44(4), 191-204, 1991.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.optimize import least_squares
from scipy.signal import detrend, welch

DOF = ("north_m", "east_m", "down_m", "roll_deg", "pitch_deg", "yaw_deg")
JITTER_BAND_HZ = (0.5, 2.0)
HOVER_WINDOW_S = (197.4, 211.2)


@dataclass(frozen=True)
class DofSpectrum:
    """Parametric PSD of one degree of freedom (units of the DoF name)."""

    rms: float
    corner_hz: float
    slope: float
    band_rms: float = 0.0  # extra RMS in JITTER_BAND_HZ

    def shape(self, f_hz: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + (np.abs(f_hz) / self.corner_hz) ** self.slope)

    def to_dict(self) -> dict:
        return {"rms": round(self.rms, 5), "corner_hz": round(self.corner_hz, 4),
                "slope": round(self.slope, 3), "band_rms": round(self.band_rms, 5)}


def _log_hover_series(path: str | Path) -> tuple[float, dict[str, np.ndarray]]:
    """Sample rate and the six hover series from ATT (attitude) and EKF1 (position)."""
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(str(path))
    rows: dict[str, list] = {"ATT": [], "EKF1": []}
    while (m := log.recv_match(type=list(rows))) is not None:
        t_s = m.TimeMS / 1e3
        if HOVER_WINDOW_S[0] <= t_s <= HOVER_WINDOW_S[1]:
            rows[m.get_type()].append(m)
    att, ekf = rows["ATT"], rows["EKF1"]
    t_s = np.array([m.TimeMS for m in att]) / 1e3
    fs_hz = 1.0 / float(np.median(np.diff(t_s)))
    yaw = np.unwrap(np.radians([m.Yaw for m in att]))
    series = {
        "north_m": np.array([m.PN for m in ekf]), "east_m": np.array([m.PE for m in ekf]),
        "down_m": np.array([m.PD for m in ekf]), "roll_deg": np.array([m.Roll for m in att]),
        "pitch_deg": np.array([m.Pitch for m in att]), "yaw_deg": np.degrees(yaw),
    }
    return fs_hz, series


def fit_spectrum(x: np.ndarray, fs_hz: float) -> DofSpectrum:
    """Fit :class:`DofSpectrum` to one detrended series (Welch, least squares on log S)."""
    x = detrend(np.asarray(x, float), type="linear")
    f, s = welch(x, fs=fs_hz, nperseg=min(len(x), 64))
    f, s = f[1:], s[1:]

    def resid(p):
        log_s0, log_fc, slope = p
        return np.log(s) - (log_s0 - np.log1p((f / np.exp(log_fc)) ** slope))

    fit = least_squares(resid, [np.log(s[0]), np.log(0.3), 2.0],
                        bounds=([-60, np.log(0.02), 0.5], [10, np.log(5.0), 8.0]))
    log_s0, log_fc, slope = fit.x
    model = np.exp(log_s0) / (1 + (f / np.exp(log_fc)) ** slope)
    band = (f >= JITTER_BAND_HZ[0]) & (f <= JITTER_BAND_HZ[1])
    df = f[1] - f[0]
    extra = max(0.0, float(np.sum(s[band] - model[band]) * df))
    return DofSpectrum(float(np.std(x)), float(np.exp(log_fc)), float(slope), float(np.sqrt(extra)))


def fit_hover_log(path: str | Path) -> dict[str, DofSpectrum]:
    """Spectra of the six hover DoF of the real log.

    ``rms``, ``corner_hz`` (f_c), ``slope`` (p) and ``band_rms`` are fitted once to the
    hands-off hover 197.4-211.2 s of ``ardupilot_copter33_pixhawk_cmac_log171.bin`` (Welch
    periodogram, least squares on log S), so that sessions do not need the log. The extra
    attitude band is the jitter a low-order roll-off under-predicts and that a hard-mounted
    camera passes straight into the image.
    """
    fs_hz, series = _log_hover_series(path)
    return {name: fit_spectrum(series[name], fs_hz) for name in DOF}


def _shaped_noise(rng: np.random.Generator, n: int, fs_hz: float, shape) -> np.ndarray:
    """Zero-mean unit-RMS series whose PSD is proportional to ``shape(f)``."""
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    amp = np.sqrt(shape(f))
    amp[0] = 0.0
    phase = rng.uniform(0, 2 * np.pi, f.size)
    x = np.fft.irfft(amp * np.exp(1j * phase), n)
    return x / np.std(x)


def _band(f: np.ndarray) -> np.ndarray:
    return ((f >= JITTER_BAND_HZ[0]) & (f <= JITTER_BAND_HZ[1])).astype(float)


class HoverDrift:
    """Six smooth random hover signals, evaluable at any time in the session.

    ``spectra`` maps each DoF name to a :class:`DofSpectrum` (or its dict);
    ``gain`` multiplies position RMS and ``attitude_gain`` the attitude RMS so a
    scene can reach the study's magnitudes (~130 px image drift, ~4 % scale).

    On a uniform grid the Fourier amplitudes are ``sqrt(S(f) df / 2)`` with uniform random
    phases, and the series is rescaled to the exact requested RMS.
    """

    GRID_HZ = 100.0  # well above the 2 Hz jitter band; cubic splines in between

    def __init__(self, spectra: dict, duration_s: float, rng: np.random.Generator,
                 position_gain: float = 1.0, attitude_gain: float = 1.0):
        self.t0_s = -1.0
        n = int(np.ceil((duration_s + 2.0) * self.GRID_HZ)) + 1
        t = self.t0_s + np.arange(n) / self.GRID_HZ
        self._splines = {}
        for name in DOF:
            spec = spectra[name] if isinstance(spectra[name], DofSpectrum) else DofSpectrum(**spectra[name])
            gain = position_gain if name.endswith("_m") else attitude_gain
            lf_rms = np.sqrt(max(spec.rms ** 2 - spec.band_rms ** 2, 0.0))
            x = lf_rms * _shaped_noise(rng, n, self.GRID_HZ, spec.shape)
            if spec.band_rms > 0:
                x = x + spec.band_rms * _shaped_noise(rng, n, self.GRID_HZ, _band)
            self._splines[name] = make_interp_spline(t, gain * x, k=3)

    def __call__(self, t_s: np.ndarray, rates: bool = True) -> dict[str, np.ndarray]:
        """Each DoF at session times ``t_s`` (s from the first frame), and its rate (``<dof>_rate``)."""
        t_s = np.asarray(t_s, float)
        out = {}
        for name, spl in self._splines.items():
            out[name] = spl(t_s)
            if rates:
                out[name + "_rate"] = spl(t_s, nu=1)
        return out
