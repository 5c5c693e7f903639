"""Correction of frequencies for temperature / blade azimuth (bladevib_ros.fleet.conditions) and its alarms."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from bladevib_ros.bench.fleet import COLD_C, SEASONS_C, blade_catalogue, latest_baseline, one_percent_damage
from bladevib_ros.fleet import alarms as al
from bladevib_ros.fleet import conditions as cond
from bladevib_ros.fleet.alarms import ModeEstimate
from bladevib_ros.sim.damage import at_temperature, frequency_ratios
from bladevib_ros.sim.scene import load_scene

REL_STD = 0.0015  # the first mode's identified σ on an 8-min record (docs/bench/fleet.md)


def beam_blade(temperature_c, rng, damage=None, rel_std=REL_STD):
    """The scene's three modes at ``temperature_c`` (damaged by ``damage``), scattered by ``rel_std``."""
    scene = at_temperature(load_scene("ideal", duration_s=2.0), temperature_c)
    ratios = frequency_ratios(damage, 3) if damage is not None else np.ones(3)
    return [ModeEstimate(f, rel_std * f) for f in
            (m["frequency_hz"] * r * (1 + rel_std * rng.standard_normal()) for m, r in zip(scene["modes"], ratios))]


def test_temperature_shifts_every_mode_by_the_square_root_of_the_modulus():
    scene = load_scene("ideal", duration_s=2.0)
    hot, cold = at_temperature(scene, SEASONS_C[0]), at_temperature(scene, COLD_C)
    for h, c in zip(hot["modes"], cold["modes"]):
        assert c["frequency_hz"] / h["frequency_hz"] == pytest.approx(math.sqrt(1.015 / 0.988), rel=1e-9)
    assert 100 * (cold["modes"][0]["frequency_hz"] / hot["modes"][0]["frequency_hz"] - 1) > 1.0  # > 1 % alone
    with pytest.raises(ValueError, match="no modulus left"):
        at_temperature(scene, 2000.0)


def test_the_fit_recovers_the_slope_and_the_correction_follows_the_formula():
    rng = np.random.default_rng(3)
    t = np.array(SEASONS_C)
    f = 2.58 * (1 - 0.0005 * (t - 10)) * (1 + 0.001 * rng.standard_normal(len(t)))
    history = [([ModeEstimate(fi, 0.001 * fi)], {"temperature_c": ti}) for fi, ti in zip(f, t)]
    fit = cond.fit_mode(history, 2.58, ["temperature_c"])
    (b,), ((var,),) = fit.slope_hz, fit.slope_cov
    assert fit.names == ("temperature_c",) and fit.n == len(t)
    assert abs(b - (-0.0005 * 2.58)) < 3 * math.sqrt(var) and math.sqrt(var) < 0.2 * abs(b)
    m = ModeEstimate(2.60, 0.003)
    c = fit.correct(m, {"temperature_c": -5.0}, {"temperature_c": 22.0})
    assert c.frequency_hz == pytest.approx(2.60 - b * (-27.0))
    assert c.std_hz == pytest.approx(math.sqrt(0.003 ** 2 + 27.0 ** 2 * var))
    assert c.raw == m and c.corrected_for == ("temperature_c",)
    assert fit.correct(m, {}, {"temperature_c": 22.0}) is m  # a condition not recorded: as measured


def test_no_fit_without_spread_or_without_enough_inspections():
    flat = [([ModeEstimate(2.58, 0.003)], {"temperature_c": 20.0 + 0.5 * k}) for k in range(8)]
    assert cond.fit_mode(flat, 2.58, ["temperature_c"]) is None  # 3.5 °C < MIN_SPREAD
    few = [([ModeEstimate(2.58, 0.003)], {"temperature_c": t}) for t in (0.0, 20.0, 10.0)]
    assert cond.fit_mode(few, 2.58, ["temperature_c"]) is None  # 3 points: 1 degree of freedom
    assert cond.fit_mode(few + few[:1], 2.58, ["temperature_c"]) is not None
    assert cond.fit_blade(few, []) == []
    together = [([ModeEstimate(2.58, 0.003)], {"temperature_c": t, "cos_azimuth": t / 30}) for t in range(0, 40, 5)]
    assert cond.fit_mode(together, 2.58, ["temperature_c", "cos_azimuth"]) is None  # collinear: no fit


def test_temperature_and_azimuth_are_fitted_together():
    rng = np.random.default_rng(5)
    rows = []
    for k in range(12):
        t, az = rng.uniform(-5, 30), rng.uniform(0, 360)
        x = cond.conditions_of({"temperature_c": t, "blade_azimuth_deg": az})
        f = 2.58 * (1 - 0.0005 * t + 0.004 * x["cos_azimuth"]) * (1 + 0.0005 * rng.standard_normal())
        rows.append(([ModeEstimate(f, 0.0005 * f)], x))
    fit = cond.fit_mode(rows, 2.58, ["cos_azimuth", "temperature_c"])
    assert fit.names == ("cos_azimuth", "temperature_c")
    assert fit.slope_hz == pytest.approx((0.004 * 2.58, -0.0005 * 2.58), rel=0.15)
    assert cond.conditions_of({"blade_azimuth_deg": 180.0}) == {"cos_azimuth": -1.0}
    assert cond.conditions_of({"temperature_c": None}) == {}


@pytest.mark.parametrize("seed", range(3))
def test_a_cold_inspection_raises_no_alarm_once_corrected_and_damage_it_hid_is_flagged(tmp_path, seed):
    """The beam's frequencies with the identified σ: 8 seasons, then −5 °C healthy and 1 % damaged."""
    rng = np.random.default_rng(seed)
    history = [beam_blade(t, rng) for t in SEASONS_C]
    healthy, damaged = beam_blade(COLD_C, rng), beam_blade(COLD_C, rng, one_percent_damage())
    temperatures = SEASONS_C + (COLD_C,)
    with blade_catalogue(tmp_path / "raw.sqlite", history + [healthy], [None] * len(temperatures)) as cat:
        raw = latest_baseline(cat, tmp_path)
    assert raw["change_pct"] > 0.5 and raw["alarm"] and "raw" not in raw  # no temperature: a false alarm
    with blade_catalogue(tmp_path / "h.sqlite", history + [healthy], temperatures) as cat:
        c = latest_baseline(cat, tmp_path)
    assert c["corrected_for"] == ["temperature_c"] and c["raw"]["change_pct"] == pytest.approx(raw["change_pct"])
    shift_pct = 100 * (math.sqrt(1.015 / 0.988) - 1)  # 22 → −5 °C: +1.36 %
    assert not c["alarm"] and c["raw"]["change_pct"] - c["change_pct"] == pytest.approx(shift_pct, abs=0.3)
    with blade_catalogue(tmp_path / "d.sqlite", history + [damaged], temperatures) as cat:
        d = latest_baseline(cat, tmp_path)
    assert d["raw"]["change_pct"] > -0.6 and d["alarm"] and d["change_pct"] == pytest.approx(-1.0, abs=0.5)


def test_false_alarm_rate_after_correction_is_below_the_normal_tail():
    """2 000 healthy blades over the seasons, the fit and its uncertainty as `fleet report` uses them."""
    rng = np.random.default_rng(11)
    raised = 0
    for _ in range(2_000):
        f = 2.58 * np.sqrt(1 - 0.001 * (np.array(SEASONS_C + (COLD_C,)) - 10)) * (1 + REL_STD * rng.standard_normal(9))
        modes = [[ModeEstimate(x, REL_STD * x)] for x in f]
        xs = [{"temperature_c": t} for t in SEASONS_C + (COLD_C,)]
        fits = cond.fit_blade(list(zip(modes[:-1], xs[:-1])), ["temperature_c"])
        latest = cond.correct_modes(modes[-1], fits, xs[-1], xs[0])
        raised += bool(al.alarms_of(al.baseline_comparisons(latest, modes[0])))
    assert raised / 2_000 < 0.0027 * 2  # the 3-σ two-sided tail, with room for the fit's own scatter


def test_sisters_inspected_at_different_temperatures_are_compared_alike(tmp_path):
    """A at dawn (0 °C), B and C in the afternoon (20 °C): raw, A stands out by +0.5 %; corrected, none does."""
    from bladevib_ros.fleet.catalogue import Catalogue
    from bladevib_ros.fleet.report import fleet_document

    rng = np.random.default_rng(2)
    with Catalogue(tmp_path / "f.sqlite") as cat:
        for blade, latest_c in (("A", 0.0), ("B", 20.0), ("C", 20.0)):
            for k, t in enumerate(SEASONS_C + (latest_c,)):
                ins, _ = cat.add_inspection(tmp_path / f"{blade}{k}", "T1", blade, f"{2017 + k}-06-01",
                                            sha256=f"{blade}{k}", temperature_c=t)
                modes = [{"frequency_hz": m.frequency_hz, "frequency_std_hz": m.std_hz / 3, "flags": []}
                         for m in beam_blade(t, rng, rel_std=REL_STD / 3)]
                cat.store_result(ins, "0.1.0", {"error": None, "out_dir": f"/r/{blade}{k}", "modal": {"modes": modes}})
        doc = fleet_document(cat.report_rows(), tmp_path)
    a1 = next(c for c in doc["turbines"][0]["blades"][0]["sister"]["comparisons"] if c["mode"] == 1)
    assert a1["raw"]["change_pct"] > 0.8 and abs(a1["raw"]["sigma"]) > 3  # would have been an alarm
    assert doc["alarms"] == [] and abs(a1["change_pct"]) < 0.3


def test_fleet_report_names_the_correction(tmp_path):
    rng = np.random.default_rng(0)
    history = [beam_blade(t, rng) for t in SEASONS_C]
    blade_catalogue(tmp_path / "fleet.sqlite", history + [beam_blade(COLD_C, rng, one_percent_damage())],
                    SEASONS_C + (COLD_C,)).close()
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "fleet", "report", "--out", "rep"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stdout.splitlines() if "ALARM baseline" in x)
    assert "mode 1: -" in line and "corrected for temperature_c, as measured +" in line
    doc = json.loads((tmp_path / "rep" / "fleet.json").read_text())
    assert doc["alarms"][0]["corrected_for"] == ["temperature_c"] and doc["alarms"][0]["raw"]["change_pct"] > 0
    slope = doc["turbines"][0]["blades"][0]["conditions"][0]["slopes"]["temperature_c"]["pct_per_unit"]
    assert slope == pytest.approx(-0.05, abs=0.015)  # √(1 − 0.001 ΔT): −0.05 %/°C
    html = (tmp_path / "rep" / "fleet.html").read_text()
    assert "as measured, before correction" in html and "-5 °C" in html
