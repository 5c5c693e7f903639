"""Sister-blade and baseline alarm statistics on synthetic mode lists (bladevib_ros.fleet.alarms)."""
import math

import numpy as np
import pytest

from bladevib_ros.fleet import alarms as al
from bladevib_ros.fleet.alarms import ModeEstimate


def modes(*freqs_hz, rel_std=0.002, flags=()):
    return [ModeEstimate(f, rel_std * f, tuple(flags)) for f in freqs_hz]


def test_missing_or_nan_std_falls_back_to_the_default_relative_uncertainty():
    assert ModeEstimate.from_modal({"frequency_hz": 2.0}).std_hz == pytest.approx(2.0 * al.DEFAULT_REL_STD)
    assert ModeEstimate.from_modal({"frequency_hz": 2.0, "frequency_std_hz": float("nan")}).std_hz == pytest.approx(0.01)
    assert ModeEstimate.from_modal({"frequency_hz": 2.0, "frequency_std_hz": 0.004, "flags": ["weak"]}) == \
        ModeEstimate(2.0, 0.004, ("weak",))


def test_a_blade_one_percent_low_is_the_one_alarm_of_its_turbine():
    blades = {"A": modes(2.580, 11.36), "B": modes(2.582, 11.35), "C": modes(2.554, 11.36)}
    found = {b: al.alarms_of(cs) for b, cs in al.sister_comparisons(blades).items()}
    assert found["A"] == [] and found["B"] == []  # they differ from C, not from each other
    (c,) = found["C"]
    assert c.mode == 1 and c.reference_hz == 2.580  # the nearer sister
    assert c.change_pct == pytest.approx(100 * (2.554 / 2.580 - 1))
    assert c.sigma == pytest.approx((2.554 - 2.580) / math.hypot(0.002 * 2.554, 0.002 * 2.580))


@pytest.mark.parametrize("drop", [0.01, 0.03, 0.06])
def test_the_healthy_sisters_of_a_damaged_blade_raise_nothing(drop):
    # A and B differ from C, not from each other: each is judged by the nearer sister
    blades = {"A": modes(2.580), "B": modes(2.583), "C": modes(2.58 * (1 - drop))}
    found = {b: al.alarms_of(cs) for b, cs in al.sister_comparisons(blades).items()}
    assert found["A"] == [] and found["B"] == [] and len(found["C"]) == 1


def test_the_same_change_with_a_large_uncertainty_is_no_alarm():
    blades = {"A": modes(2.580, rel_std=0.01), "B": modes(2.582, rel_std=0.01), "C": modes(2.554, rel_std=0.01)}
    cs = al.sister_comparisons(blades)["C"]
    assert abs(cs[0].sigma) < 3 and al.alarms_of(cs) == []


def test_a_certain_but_tiny_change_is_no_alarm():
    blades = {"A": modes(2.580, rel_std=1e-5), "B": modes(2.580, rel_std=1e-5), "C": modes(2.575, rel_std=1e-5)}
    (c,) = al.sister_comparisons(blades)["C"]
    assert c.sigma < -100 and abs(c.change_pct) < al.MIN_CHANGE_PCT and not c.alarming()


def test_a_blade_between_its_sisters_is_no_outlier():
    blades = {"A": modes(2.50), "B": modes(2.55), "C": modes(2.60)}
    (b,) = al.sister_comparisons(blades)["B"]
    assert abs(b.sigma) > 3 and not b.consistent and not b.alarming()
    assert all(al.alarms_of(cs) for k, cs in al.sister_comparisons(blades).items() if k != "B")


def test_modes_are_numbered_alike_when_one_blade_misses_one():
    blades = {"A": modes(2.58, 11.36, 22.3), "B": modes(11.35, 22.2), "C": modes(2.58, 11.0, 22.3)}
    cs = al.sister_comparisons(blades)
    assert [c.mode for c in cs["B"]] == [2, 3]
    c2 = next(c for c in cs["C"] if c.mode == 2)
    assert c2.frequency_hz == 11.0 and c2.alarming()


def test_near_nyquist_modes_are_not_compared():
    blades = {"A": modes(2.58, 14.0), "B": modes(2.58, 14.0), "C": modes(2.58) + modes(13.0, flags=("near_nyquist",))}
    assert [c.mode for c in al.sister_comparisons(blades)["C"]] == [1]


def test_one_blade_has_no_sisters():
    assert al.sister_comparisons({"A": modes(2.58)}) == {"A": []}


def test_baseline_drop_is_flagged_and_numbered_by_the_baseline():
    base = modes(2.58, 11.36)
    now = modes(11.36 * 0.99)  # the first mode was not found this time
    (c,) = al.baseline_comparisons(now, base)
    assert c.mode == 2 and c.change_pct == pytest.approx(-1.0) and c.alarming()
    assert al.baseline_comparisons(modes(2.58, 11.36), base)[0].sigma == pytest.approx(0.0)


def test_false_alarm_rate_of_healthy_turbines_is_below_the_normal_tail():
    """5 000 healthy turbines: frequencies scattered by exactly their stated σ."""
    rng = np.random.default_rng(7)
    n, f0, rel = 5_000, np.array([2.58, 11.36]), 0.003
    raised = 0
    for _ in range(n):
        f = f0 * (1 + rel * rng.standard_normal((3, 2)))
        blades = {b: [ModeEstimate(x, rel * x0) for x, x0 in zip(row, f0)] for b, row in zip("ABC", f)}
        raised += any(al.alarms_of(cs) for cs in al.sister_comparisons(blades).values())
    # a blade alarms only when it is >= 3 σ from both sisters: far rarer than 2 x 3 x 0.27 %
    assert raised / n < 0.002
