"""The spectral refinements of ambient modes: Whittle's spectral slope, the shape-filtered PSD."""
import numpy as np
from scipy.signal import cont2discrete, lfilter

from bladevib_ros.core import spectral


def _sdof(f_hz, zeta, fs_hz, n, rng, fine=20, output="acceleration"):
    """White-force SDOF response (ZOH at ``fine`` × fs), displacement or acceleration."""
    w, dt = 2 * np.pi * f_hz, 1 / (fs_hz * fine)
    u = rng.normal(size=n * fine)
    (nd, dd, _), (nv, dv, _) = [cont2discrete((num, [1, 2 * zeta * w, w * w]), dt, method="zoh")
                                for num in ([1.0], [1.0, 0.0])]
    q = lfilter(nd.ravel(), dd, u)
    if output == "displacement":
        return q[::fine]
    return (u - 2 * zeta * w * lfilter(nv.ravel(), dv, u) - w * w * q)[::fine]


def test_whittle_slope_takes_up_an_acceleration_spectrum():
    # An acceleration PSD is f⁴ × the displacement's: with γ = 0 the fitted peak leans to the
    # rising side (+0.16..+0.67 % over 600 s, where Au's c.o.v. is 0.05 %); γ free removes it.
    err0, err1, gam = [], [], []
    for seed in range(4):
        a = _sdof(2.0, 0.02, 50.0, 30000, np.random.default_rng(seed))
        flat = spectral.whittle_sdof(a, 50.0, 2.006, 0.024)
        tilted = spectral.whittle_sdof(a, 50.0, 2.006, 0.024, slope=True)
        assert flat.success and tilted.success and tilted.nll <= flat.nll + 1e-9
        err0.append(flat.freq_hz / 2.0 - 1)
        err1.append(tilted.freq_hz / 2.0 - 1)
        gam.append(tilted.slope)
    assert np.mean(err0) > 1e-3 and abs(np.mean(err1)) < 0.5 * np.mean(err0)
    assert 2 < np.mean(gam) < 6 and flat.slope == 0.0


def test_whittle_without_slope_on_a_displacement_is_unbiased():
    err = [spectral.whittle_sdof(_sdof(2.0, 0.02, 50.0, 30000, np.random.default_rng(s), output="displacement"),
                                 50.0, 2.006, 0.024).freq_hz / 2.0 - 1 for s in range(4)]
    assert abs(np.mean(err)) < 1e-3


def test_shape_filtered_psd_shows_a_close_mode_hidden_under_a_stronger_one():
    rng = np.random.default_rng(3)
    fs, n = 20.0, 12000
    strong, weak = np.array([1.0, 0.1, 0.5]), np.array([-0.1, 1.0, 0.0])
    Y = (np.outer(_sdof(1.20, 0.015, fs, n, rng, output="displacement"), strong)
         + 0.15 * np.outer(_sdof(1.35, 0.015, fs, n, rng, output="displacement"), weak))
    Y += 0.002 * rng.normal(size=Y.shape) * Y.std()
    spec = spectral.welch_csd(Y, fs, n // 8)
    s1_peaks = [pk.freq_hz for pk in spectral.fdd_peaks(spec, 1.0, 1.6, 6.0)]
    assert not any(abs(f - 1.35) < 0.05 for f in s1_peaks)  # s1 follows the strong mode's skirt there
    assert spectral.shape_peak_snr(spec, weak, 1.35, 0.05) >= 10.0
    assert spectral.shape_peak_snr(spec, weak, 3.0, 0.05) < 6.0  # no mode there
