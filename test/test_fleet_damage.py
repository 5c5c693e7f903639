"""The damaged-blade simulation (bladevib_ros.sim.damage) and the alarms it must raise."""
import numpy as np
import pytest

from bladevib_ros.bench.fleet import one_percent_damage, seasonal_trial, turbine_trial
from bladevib_ros.sim.damage import Damage, beam_modes, damaged_scene, frequency_ratios, stiffness_loss_for_drop
from bladevib_ros.sim.dynamics import BETA_L, ModalResponse, cantilever_shape
from bladevib_ros.sim.scene import load_scene


def test_healthy_beam_is_the_analytic_cantilever():
    w, xi, shapes = beam_modes(None)
    assert w == pytest.approx(np.array(BETA_L) ** 2, rel=1e-5)
    for k in range(4):
        assert np.max(np.abs(shapes[:, k] - cantilever_shape(k + 1, xi))) < 1e-6


def test_root_damage_lowers_the_first_mode_most_and_more_loss_lowers_it_more():
    root, tip = frequency_ratios(Damage(0.1, 0.2)), frequency_ratios(Damage(0.9, 0.2))
    assert root[0] < tip[0] < 1 and root[0] < min(root[1:])
    assert frequency_ratios(Damage(0.2, 0.3))[0] < frequency_ratios(Damage(0.2, 0.1))[0]


def test_the_loss_for_a_one_percent_drop():
    loss = stiffness_loss_for_drop(1.0, 0.2, 0.05)
    assert 0.05 < loss < 0.5
    assert frequency_ratios(Damage(0.2, loss))[0] == pytest.approx(0.99, abs=1e-5)
    with pytest.raises(ValueError, match="no stiffness loss"):
        stiffness_loss_for_drop(30.0, 0.9, 0.01)


def test_a_damaged_scene_moves_frequencies_and_shapes_in_the_simulator():
    scene = load_scene("ideal", duration_s=2.0)
    damaged = damaged_scene(scene, Damage(0.2, 0.5, 0.1))
    ratios = frequency_ratios(Damage(0.2, 0.5, 0.1))
    for healthy, hurt in zip(scene["modes"], damaged["modes"]):
        assert hurt["frequency_hz"] == pytest.approx(healthy["frequency_hz"] * ratios[healthy["order"] - 1], rel=1e-8)
    load_scene(damaged)  # still a valid scene (the tabulated shape keys pass validation)
    xi = np.array(scene["points"]["blade_spans_m"]) / scene["blade"]["length_m"]
    rng = np.random.default_rng(0)
    before = ModalResponse(scene["modes"], scene["excitation"], 2.0, rng).shapes(xi)
    after = ModalResponse(damaged["modes"], damaged["excitation"], 2.0, rng).shapes(xi)
    mac = [(a @ b) ** 2 / ((a @ a) * (b @ b)) for a, b in zip(before.T, after.T)]
    assert np.max(np.abs(after - before)) > 0.01 and min(mac) > 0.95  # changed, still the same mode


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_one_percent_drop_is_flagged_and_healthy_turbines_raise_nothing(seed):
    """Per seed: three healthy blades (no alarm), then blade C 1 % down on mode 1 (flagged, sisters quiet).

    8-min records: at 4 min the identified σ of mode 1 (0.2 %) flags only 6 seeds of 10
    (docs/bench/fleet.md)."""
    trial = turbine_trial(seed, 480.0, one_percent_damage())
    assert trial["false"] == []
    assert trial["flagged"], f"mode 1 of the damaged blade: {trial['c1']}"
    assert trial["sisters_flagged"] == []


@pytest.mark.slow
def test_temperature_alone_raises_no_alarm_once_corrected_and_a_one_percent_drop_still_does(tmp_path):
    """Identified 8-min records of a blade over the seasons (22 … −2 °C), then at −5 °C, seeds 0-2:
    +1.36 % from temperature alone, a false alarm as measured and none corrected; the 1 % drop,
    hidden as measured, is recovered by the correction and flagged on 2 of these 3 seeds (seed 1 at
    −2.99 σ; 9 of 10 seeds in docs/bench/fleet.md)."""
    trials = [seasonal_trial(seed, 480.0, one_percent_damage(), tmp_path) for seed in range(3)]
    for t in trials:
        healthy, damaged = t["healthy"], t["damaged"]
        assert healthy["raw"]["change_pct"] > 1.0 and healthy["raw"]["sigma"] >= 3
        assert healthy["corrected_for"] == ["temperature_c"] and not healthy["alarm"]
        assert damaged["raw"]["change_pct"] > -0.5 and damaged["change_pct"] == pytest.approx(-1.0, abs=0.3)
        assert damaged["sigma"] < -2.5
    assert sum(t["damaged"]["alarm"] for t in trials) >= 2
