"""Elliptic high-pass (core.filters): design, causal streaming, zero phase, group delay."""
import numpy as np
import pytest
from scipy import signal

from bladevib_ros.core.filters import (FilterError, HighpassParams, StreamingHighpass, design_highpass,
                                       group_delay_s, highpass_zero_phase)

FS = 60.0


def _gain_db(sos, f_hz):
    _, h = signal.sosfreqz(sos, worN=np.atleast_1d(f_hz), fs=FS)
    return 20 * np.log10(np.abs(h))


def test_design_meets_order_stopband_and_ripple():
    p = HighpassParams()
    sos = design_highpass(FS, p)
    assert sos.shape == (4, 6)  # 7th order: 3 biquads + 1 first-order section
    z, poles, _ = signal.sos2zpk(sos)
    assert np.sum(np.abs(poles) > 0) == 7
    stop = _gain_db(sos, np.linspace(0.01, 0.25, 200))  # below the transition band (0.27-0.5 Hz)
    assert stop.max() <= -p.stopband_db + 0.5
    passband = _gain_db(sos, np.linspace(0.6, 29.0, 400))
    assert passband.max() <= 1e-6 and passband.min() >= -p.ripple_db - 1e-6


def test_streaming_equals_batch_and_skips_nan():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 3))
    hp = StreamingHighpass(FS, 3)
    y = np.array([hp.step(row) for row in x])
    ref = signal.sosfilt(design_highpass(FS), x, axis=0)
    np.testing.assert_allclose(y, ref, atol=1e-10)
    # a NaN sample gives NaN and leaves that channel's state untouched
    hp2 = StreamingHighpass(FS, 1)
    seq = [hp2.step(np.array([v])) for v in [1.0, 2.0, np.nan, 3.0]]
    hp3 = StreamingHighpass(FS, 1)
    ref3 = [hp3.step(np.array([v])) for v in [1.0, 2.0, 3.0]]
    assert np.isnan(seq[2][0])
    np.testing.assert_allclose(seq[3], ref3[2])


def test_zero_phase_removes_drift_without_delay():
    t = np.arange(0, 60, 1 / FS)
    vib = np.sin(2 * np.pi * 2.5 * t)
    drift = 50 * np.sin(2 * np.pi * 0.05 * t) + 20 * np.sin(2 * np.pi * 0.13 * t + 1)
    y = highpass_zero_phase(vib + drift, FS)
    core = slice(int(15 * FS), int(45 * FS))  # away from the edge transients of the long filter
    # what remains is the pass-band ripple, applied twice (2 x 0.1 dB ~ 2.3 % of the amplitude)
    assert np.sqrt(np.mean((y[core] - vib[core]) ** 2)) < 0.025
    lag = np.argmax(np.correlate(y[core], vib[core], mode="full")) - (len(vib[core]) - 1)
    assert lag == 0
    with pytest.raises(FilterError):
        highpass_zero_phase(np.array([1.0, np.nan] * 100), FS)


def test_group_delay_matches_a_tone_burst():
    f0 = 2.5
    sos = design_highpass(FS)
    t = np.arange(0, 40, 1 / FS)
    env = np.exp(-0.5 * ((t - 20) / 1.5) ** 2)
    y = signal.sosfilt(sos, env * np.sin(2 * np.pi * f0 * t))
    out_env = np.abs(signal.hilbert(y))
    in_env = np.abs(signal.hilbert(env * np.sin(2 * np.pi * f0 * t)))
    delay = (np.sum(t * out_env ** 2) / np.sum(out_env ** 2)) - (np.sum(t * in_env ** 2) / np.sum(in_env ** 2))
    assert delay == pytest.approx(group_delay_s(sos, f0, FS)[0], abs=0.01)
    assert group_delay_s(sos, 20.0, FS)[0] < group_delay_s(sos, 1.0, FS)[0]


@pytest.mark.parametrize("fs, p", [(0.0, HighpassParams()), (0.8, HighpassParams()),
                                   (60.0, HighpassParams(ripple_db=100.0))])
def test_bad_design_raises(fs, p):
    with pytest.raises(FilterError):
        design_highpass(fs, p)
