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
