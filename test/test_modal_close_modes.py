"""Closely spaced modes through ``bladevib modal``: the simulated 5-channel frame (synthetic,
sim/modal_records.py FRAME), 8 modes 1.2-9.7 Hz, the first two 0.2 Hz apart."""
import numpy as np
import pytest

from bladevib_ros.bench.modal_frame import run_cli
from bladevib_ros.core.identification import au_cov
from bladevib_ros.sim.modal_records import FRAME, frame_record


@pytest.mark.parametrize("duration_s", [240.0, 60.0])
def test_frame_every_close_mode_found_within_au_scatter(duration_s, tmp_path):
    # Seed 7003 at 60 s lost the 1.40 Hz mode under the 1.20 Hz mode's s1 before the shape-filtered claim.
    run = run_cli(duration_s, 7003, tmp_path)
    f = np.array(run.freq_hz)
    assert np.isfinite(f).all(), f"missed: {FRAME.freq_hz[~np.isfinite(f)]}"
    au = np.array([au_cov(ft, zt, duration_s)[0] for ft, zt in zip(FRAME.freq_hz, FRAME.damping)])
    assert np.all(np.abs(f / FRAME.freq_hz - 1) <= 4 * au), 100 * (f / FRAME.freq_hz - 1)
    assert min(run.mac[:2]) >= 0.95  # the close pair keeps its own (orthogonal) shapes
    assert run.spurious <= 2


def test_frame_record_is_what_the_docstring_says():
    t, acc = frame_record(60.0, 1)
    assert acc.shape == (3000, len(FRAME.channels)) and np.allclose(np.diff(t), 1 / 50)
    assert abs(FRAME.shapes[0] @ FRAME.shapes[1]) / np.linalg.norm(FRAME.shapes[0]) / np.linalg.norm(FRAME.shapes[1]) < 0.2
    # The close pair shows in the spectrum of the channels along its own axis.
    spec = np.abs(np.fft.rfft(acc[:, [2, 3]], axis=0)) ** 2
    freq = np.fft.rfftfreq(t.size, 1 / 50)
    for col, f0 in ((0, FRAME.freq_hz[0]), (1, FRAME.freq_hz[1])):
        band = (freq > 1.0) & (freq < 1.6)
        assert abs(freq[band][np.argmax(spec[band, col])] - f0) < 0.05


def test_more_modes_than_channels_each_mode_again_in_its_own_band():
    # 8 modes on 5 channels: the whole-range SSI-cov model carries the low modes' correlation
    # errors into the 9.67 Hz mode (RMS 1.57 x Au over these records without the band estimate, 1.06 with).
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac

    T = 60.0
    err = np.full((16, FRAME.freq_hz.size), np.nan)
    methods = []
    for s in range(16):
        t, acc = frame_record(T, 100 + s)
        modes = identify(t, acc, FRAME.channels).modes
        for k, ft in enumerate(FRAME.freq_hz):
            near = [md for md in modes if abs(md.frequency_hz / ft - 1) <= 0.05]
            md = max(near, key=lambda md: mac(md.shape, FRAME.shapes[k]))
            err[s, k] = md.frequency_hz / ft - 1
            methods.append((k, md.method))
    # the close pair has no mode below its band: the whole range's estimate stands
    assert all(mt == "ssi-cov" for k, mt in methods if k < 2), sorted(set(methods))
    upper = [mt for k, mt in methods if k >= 2]
    assert upper.count("ssi-cov+band") >= 0.9 * len(upper), sorted(set(upper))
    au = np.array([au_cov(ft, zt, T)[0] for ft, zt in zip(FRAME.freq_hz, FRAME.damping)])
    rms_au = np.sqrt(np.mean(err ** 2, axis=0)) / au
    assert rms_au[-1] <= 1.3, rms_au
    assert rms_au.max() <= 1.8, rms_au  # no mode pays for it (every mode 1.3-1.8 without)


def test_no_more_modes_than_channels_keeps_the_whittle_fit():
    from bladevib_ros.core.modal import identify
    from bladevib_ros.sim.modal_records import ambient, cantilever, stamps

    truth = cantilever(5, 0.8, (0.01,) * 3)
    rng = np.random.default_rng(2000)
    t = stamps(120.0, 60.0, rng, jitter_s=0.001, drop_fraction=0.02)
    modes = identify(t, ambient(truth, t, 0.05, rng), truth.channels).modes
    assert len(modes) == 3 and all(md.method == "ssi-cov+whittle" for md in modes), [md.method for md in modes]


def test_floor_probability_is_the_rate_of_an_estimator_at_au_floor():
    from bladevib_ros.bench.modal_frame import floor_probability

    p_mode, p10 = floor_probability(240.0, 0.3, 10)
    sigma = np.array([100 * au_cov(ft, zt, 240.0)[0] for ft, zt in zip(FRAME.freq_hz, FRAME.damping)])
    draws = np.random.default_rng(0).normal(0.0, sigma, (20000, sigma.size))  # unbiased errors at Au's floor
    rate = np.mean(np.all(np.abs(draws) <= 0.3, axis=1))
    assert abs(rate - np.prod(p_mode)) < 4 * np.sqrt(rate * (1 - rate) / draws.shape[0])
    assert np.isclose(p10, np.prod(p_mode) ** 10) and 1e-4 < p10 < 1e-3  # 240 s, 0.3 %, 10 records: 3.8e-4
