"""The leading-window search for fast-dying modes of an impact record (core/transient.py), on
simulated impacts (sim/modal_records.py) in the LADISK beam's layout."""
import numpy as np
import pytest

from bladevib_ros.core import ssi, transient
from bladevib_ros.core.modal import identify
from bladevib_ros.sim.modal_records import ambient, cantilever, free_free_beam, impact_record, stamps

FREQ_HZ, DAMPING = (696.0, 1898.0, 3668.0), (0.0047, 0.003, 0.002)


def _impact(m, a3, seed):
    truth = free_free_beam(m, FREQ_HZ, DAMPING)
    t, Y = impact_record(truth, [1.2e-3, 5e-4, a3], 15000.0, 0.25, 1.5e-4, seed, common_fraction=0.3)
    return truth, t, Y


def test_a_weak_fast_dying_mode_is_found_and_flagged():
    truth, t, Y = _impact(15, 1e-4, 900)
    res = identify(t, Y, truth.channels)
    third = [md for md in res.modes if abs(md.frequency_hz / FREQ_HZ[2] - 1) <= 1e-3]
    assert len(third) == 1 and {"weak", "leading_window"} <= set(third[0].flags)
    assert third[0].method == "ssi-cov-leading" and third[0].false_alarm <= transient.FALSE_ALARM
    assert ssi.mac(third[0].shape, truth.shapes[2]) >= 0.9
    assert len(res.modes) == 3


@pytest.mark.parametrize("m", [15, 5])
def test_no_mode_is_invented_where_there_is_none(m):
    """Impacts without the third mode: the onset test finds nothing (its false-alarm rate is 1 % a record)."""
    for seed in range(910, 914):
        truth, t, Y = _impact(m, 0.0, seed)
        known = [(f, phi) for f, phi in zip(FREQ_HZ[:2], truth.shapes[:2])]
        assert transient.leading_modes(Y, 15000.0, 156.0, 7125.0, known, ssi.SsiParams()) == []


def test_a_stationary_record_is_not_searched():
    truth = cantilever(5, 0.8, (0.01, 0.01, 0.01))
    rng = np.random.default_rng(3)
    t = stamps(60.0, 60.0, rng)
    Y = ambient(truth, t, 0.05, rng)
    assert not transient._decaying(Y, 60.0, Y.shape[0] // 4, 0.5, 28.5)
    assert transient.leading_modes(Y, 60.0, 0.5, 28.5, [], ssi.SsiParams()) == []


def test_sidebands_of_a_strong_mode_keep_its_shape_and_are_not_modes():
    """A strong mode modulated by a 57 Hz swing (as the beam's camera record) shows onset peaks at
    f ± 57 Hz with its own shape: the MAC test leaves them out."""
    truth, t, Y = _impact(15, 0.0, 920)
    Y = Y + np.outer(0.3 * np.sin(2 * np.pi * 57.0 * t), np.ones(Y.shape[1])) * (Y - Y.mean(axis=0))
    known = [(f, phi) for f, phi in zip(FREQ_HZ[:2], truth.shapes[:2])]
    assert transient.leading_modes(Y, 15000.0, 156.0, 7125.0, known, ssi.SsiParams()) == []
