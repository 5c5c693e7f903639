"""Automatic modal identification against signals with known truth (sim/modal_records.py generators)."""
import json

import numpy as np
import pytest

from bladevib_ros.bench.modal import crb_damped_sinusoid
from bladevib_ros.core.identification import au_cov
from bladevib_ros.core.modal import ModalInputError, ModalParams, ModalResult, SlidingModalIdentifier, identify
from bladevib_ros.core.resample import to_uniform
from bladevib_ros.core.ssi import mac
from bladevib_ros.io.modal_json import read_modal_json, write_modal_json
from bladevib_ros.sim.modal_records import ModalTruth, ambient, cantilever, free_decay, stamps


def _match(result, truth):
    """Index of the identified mode nearest each true frequency."""
    f = np.array([m.frequency_hz for m in result.modes])
    return [int(np.argmin(np.abs(f - ft))) for ft in truth.freq_hz]


def test_free_decay_with_drops_and_jitter_meets_the_targets():
    rng = np.random.default_rng(11)
    truth = cantilever(5, 0.8, (0.005, 0.02, 0.05))
    t = stamps(30, 60, rng, jitter_s=0.002, drop_fraction=0.05)
    Y, _ = free_decay(truth, t, 20.0, 1.0, rng)  # every mode at 20 dB
    Y[rng.random(Y.shape) < 0.01] = np.nan
    res = identify(t, Y, truth.channels)
    assert res.excitation == "free_decay" and len(res.modes) == 3
    for k, j in enumerate(_match(res, truth)):
        md = res.modes[j]
        assert abs(md.frequency_hz / truth.freq_hz[k] - 1) <= 0.001
        assert abs(md.damping_ratio / truth.damping[k] - 1) <= 0.10
        assert mac(md.shape, truth.shapes[k]) >= 0.99
        assert np.max(np.abs(md.shape)) == pytest.approx(1.0)
    assert [m.frequency_hz for m in res.modes] == sorted(m.frequency_hz for m in res.modes)
    rep = res.sampling
    assert rep.jitter_rms_s == pytest.approx(0.002, rel=0.15)
    assert abs(rep.n_dropped_frames - (1800 - t.size)) <= 3


def test_a_sparsely_tracked_channel_is_left_out_not_fatal():
    """A point valid in 20 % of the frames (lost on clutter) would empty every Welch segment:
    the modes come from the other channels, its shape entry is unknown and it is reported."""
    rng = np.random.default_rng(5)
    truth = cantilever(5, 0.8, (0.01, 0.01, 0.01))
    t = stamps(30, 60, rng)
    Y, _ = free_decay(truth, t, 20.0, 1.0, rng)
    Y[rng.random(len(t)) < 0.8, 1] = np.nan
    res = identify(t, Y, truth.channels)
    assert [e["channel"] for e in res.excluded_channels] == [truth.channels[1]]
    assert res.excluded_channels[0]["missing_fraction"] > 0.7  # on the uniform grid: cells beyond bridged gaps
    assert len(res.modes) == 3 and res.channels == truth.channels
    keep = [0, 2, 3, 4]
    for k, j in enumerate(_match(res, truth)):
        md = res.modes[j]
        assert abs(md.frequency_hz / truth.freq_hz[k] - 1) <= 0.001
        assert np.isnan(md.shape[1]) and mac(md.shape[keep], truth.shapes[k][keep]) >= 0.99
    doc = res.to_dict()
    assert all(truth.channels[1] not in m["shape"] for m in doc["modes"])
    json.dumps(doc, allow_nan=False)


def test_resampling_reports_drops_jitter_and_gaps():
    rng = np.random.default_rng(2)
    t = stamps(100, 60, rng, jitter_s=0.001, drop_fraction=0.1)
    t = t[(t < 40) | (t > 41)]  # a 1 s outage
    u = to_uniform(t, np.sin(t)[:, None])
    assert u.fs_hz == pytest.approx(60, rel=1e-4)
    assert u.report.jitter_rms_s == pytest.approx(0.001, rel=0.1)
    assert abs(u.report.n_dropped_frames - (6000 - t.size)) <= 3
    assert any(g0 < 40.05 and g1 > 40.95 for g0, g1 in u.report.gaps_s)
    ok = np.isfinite(u.Y[:, 0])
    grid = u.t0_s + np.arange(u.Y.shape[0]) / u.fs_hz
    assert np.max(np.abs(u.Y[ok, 0] - np.sin(grid[ok]))) < 1e-4  # cubic spline through the true stamps


def test_ambient_within_au_bound_and_no_spurious_modes():
    truth = cantilever(5, 0.8, (0.01, 0.01, 0.01))
    T = 60.0
    errs = [[], [], []]
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        t = stamps(T, 60, rng)
        res = identify(t, ambient(truth, t, 0.05, rng), truth.channels)
        assert res.excitation == "ambient" and len(res.modes) == 3  # no spurious, none missed
        for k, j in enumerate(_match(res, truth)):
            errs[k].append(res.modes[j].frequency_hz / truth.freq_hz[k] - 1)
            assert mac(res.modes[j].shape, truth.shapes[k]) > 0.98
    for k in range(3):
        rms = np.sqrt(np.mean(np.square(errs[k])))
        # 6 trials: the RMS scatters ~±30 %; an FFT-bin estimate (1/15 Hz here) would be 10x off.
        assert rms <= 2.0 * au_cov(truth.freq_hz[k], 0.01, T)[0], (k, rms)


def test_damped_sinusoid_within_twice_the_cramer_rao_bound():
    f0, z0, amp, sigma = 2.0, 0.01, 1.0, 0.3
    errs = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        t = stamps(20, 60, rng)
        ph = rng.uniform(0, 2 * np.pi)
        wn = 2 * np.pi * f0
        y = amp * np.exp(-z0 * wn * t) * np.cos(wn * np.sqrt(1 - z0 ** 2) * t + ph) + rng.normal(0, sigma, t.size)
        res = identify(t, y[:, None], ["y"])
        assert len(res.modes) == 1 and res.modes[0].method == "decay-fit"
        errs.append(res.modes[0].frequency_hz - f0)
        crb_f, _ = crb_damped_sinusoid(t, amp, f0, z0, ph, sigma)
        # the fit's own standard error is the CRB evaluated at the estimate
        assert res.modes[0].frequency_cov * f0 == pytest.approx(crb_f, rel=0.3)
    assert np.sqrt(np.mean(np.square(errs))) <= 2.0 * crb_f


def test_excluded_rotor_harmonic_is_rejected_not_reported():
    rng = np.random.default_rng(4)
    # A narrowband rotor harmonic (3P = 0.75 Hz, varying rotor speed) looks like a light mode.
    truth = ModalTruth(np.array([0.75, 1.1, 6.9]), np.array([0.003, 0.01, 0.01]),
                  np.vstack([np.full(5, 1.0), cantilever(5, 1.1, (0.01, 0.01)).shapes]), [f"P{i}" for i in range(1, 6)])
    t = stamps(40, 60, rng)
    Y = ambient(truth, t, 0.05, rng)
    plain = identify(t, Y, truth.channels)
    assert min(abs(m.frequency_hz - 0.75) for m in plain.modes) < 0.01
    res = identify(t, Y, truth.channels, ModalParams(exclude_hz=(0.25, 0.75)))
    assert all(abs(m.frequency_hz - 0.75) > 0.05 for m in res.modes) and len(res.modes) == 2
    assert any("excluded" in r["reason"] and abs(r["frequency_hz"] - 0.75) < 0.01 for r in res.rejected)


def test_alias_of_content_above_nyquist_is_flagged():
    rng = np.random.default_rng(4)
    shapes = np.array([[1, 0.5, -0.5, -1, 0.2], [0.3, 1, 0.2, -0.6, -1.0]])
    truth = ModalTruth(np.array([8.0, 40.0]), np.array([0.01, 0.01]), shapes, [f"P{i}" for i in range(5)])
    t = stamps(30, 60, rng, jitter_s=0.002)  # jittered stamps make the alias distinguishable
    res = identify(t, ambient(truth, t, 0.05, rng), truth.channels)
    by_f = {round(m.frequency_hz): m for m in res.modes}
    assert not by_f[8].possible_alias
    assert by_f[20].possible_alias and abs(by_f[20].alias_candidates_hz[0] - 40) < 0.5


def test_baseline_shift_raises_the_alarm():
    rng = np.random.default_rng(5)
    truth = cantilever(5, 0.8, (0.01, 0.02))
    t = stamps(30, 60, rng)
    Y, _ = free_decay(truth, t, 30.0, 0.5, rng)
    ref = identify(t, Y, truth.channels)
    same = identify(t, Y, truth.channels, baseline=ref)
    assert not same.alarm and all(m.baseline and abs(m.baseline["shift_pct"]) < 1e-9 for m in same.modes)
    stiffer = ModalResult.from_dict(ref.to_dict())
    for m in stiffer.modes:
        m.frequency_hz *= 1.05  # the baseline was 5 % higher: the blade lost stiffness
    res = identify(t, Y, truth.channels, ModalParams(alarm_shift_pct=3.0), baseline=stiffer)
    assert res.alarm
    for m in res.modes:
        assert m.baseline["shift_pct"] == pytest.approx(100 * (1 / 1.05 - 1), abs=1e-6) and m.baseline["mac"] > 0.999


def test_modal_json_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    truth = cantilever(4, 1.0, (0.01, 0.02))
    t = stamps(20, 60, rng)
    res = identify(t, free_decay(truth, t, 30.0, 0.5, rng)[0], truth.channels)
    path = write_modal_json(tmp_path / "modal.json", res)
    doc = json.loads(path.read_text())
    assert [set(m) >= {"frequency_hz", "damping_ratio", "shape"} for m in doc["modes"]] == [True, True]
    assert list(doc["modes"][0]["shape"]) == truth.channels
    back = read_modal_json(path)
    assert [m.frequency_hz for m in back.modes] == [m.frequency_hz for m in res.modes]
    assert np.allclose(back.modes[1].shape, res.modes[1].shape)


def test_sliding_identifier_tracks_modes_across_windows():
    rng = np.random.default_rng(7)
    truth = cantilever(5, 0.8, (0.01, 0.01))
    t = stamps(50, 60, rng)
    Y = ambient(truth, t, 0.05, rng)
    sl = SlidingModalIdentifier(truth.channels, window_s=20.0, hop_s=5.0)
    out = [r for r in (sl.update(ti, yi) for ti, yi in zip(t, Y)) if r is not None]
    assert len(out) == 6  # windows ending at 20, 25, ..., 45 s (the last stamp is 49.98 s)
    assert all(r.duration_s == pytest.approx(20.0, abs=0.05) for r in out)
    ids = {tuple(m.track_id for m in r.modes) for r in out}
    assert ids == {(0, 1)}  # the same two tracks throughout
    last = out[-1].modes
    assert all(m.window_std_hz is not None and m.frequency_cov >= m.au_frequency_cov for m in last)
    assert sl.update(t[-1], Y[-1]) is None and sl.n_out_of_order == 1


def test_bad_input_is_an_input_error():
    with pytest.raises(ModalInputError):
        identify(np.arange(100) / 60.0, np.zeros((100, 2)), ["a"])
    with pytest.raises(ModalInputError):
        identify(np.arange(240) / 60.0, np.zeros((240, 1)), ["a"])  # 4 s: shorter than a period of 0.2 Hz


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["free_decay", "ambient"])
def test_simulator_session_ground_truth(scene):
    """The simulator's own truth signals (ground_truth.csv at the session's stamps) and modes (scene.yaml)."""
    import yaml

    from bladevib_ros.io.tables import read_table
    from bladevib_ros.sim import ensure_session

    bag = ensure_session(scene)
    doc = yaml.safe_load((bag / "scene.yaml").read_text())
    truth = doc.get("truth", doc)  # older sessions nest the truth under "truth"
    table = read_table(bag / "ground_truth.csv")
    cols = [i for i, c in enumerate(table.columns) if c.endswith(f"_d{truth['measure_axis']}_mm")]
    ids = [table.columns[i].split("_")[0] for i in cols]
    rng = np.random.default_rng(0)
    Y = table.values[:, cols] + rng.normal(0, 0.05 * truth["mm_per_px_blade"], (table.t_s.size, len(cols)))
    keep = table.t_s >= table.t_s[0] + (0.6 if scene == "free_decay" else 0.0)
    res = identify(table.t_s[keep], Y[keep], ids)
    assert 2 <= len(res.modes) <= len(truth["modes"])
    for tm in truth["modes"]:
        near = [m for m in res.modes if abs(m.frequency_hz / tm["frequency_hz"] - 1) < 0.05]
        if not near:  # a weak mode may go unreported, but never silently
            assert any(abs(r["frequency_hz"] / tm["frequency_hz"] - 1) < 0.01 for r in res.rejected)
            continue
        md = near[0]
        shape = np.array([tm["shape"][i] for i in ids])
        if scene == "free_decay":
            assert abs(md.frequency_hz / tm["frequency_hz"] - 1) <= 0.001
            assert abs(md.damping_ratio / tm["damping_ratio"] - 1) <= 0.10
        else:
            assert abs(md.frequency_hz / tm["frequency_hz"] - 1) <= 3 * md.au_frequency_cov
        assert mac(md.shape, shape) >= 0.99


def test_closely_spaced_modes_stay_apart():
    """Two modes 0.2 Hz apart at 1.3 Hz (as in a real frame's ambient test) are two clusters, not one."""
    rng = np.random.default_rng(8)
    base = cantilever(5, 1.3, (0.01, 0.01, 0.01))
    truth = ModalTruth(np.array([1.3, 1.5, base.freq_hz[1]]), np.array([0.01, 0.01, 0.01]),
                  np.vstack([base.shapes[0], base.shapes[1], base.shapes[2]]), base.channels)
    t = stamps(240, 20, rng)
    res = identify(t, ambient(truth, t, 0.05, rng), truth.channels)
    for k, j in enumerate(_match(res, truth)):
        assert abs(res.modes[j].frequency_hz / truth.freq_hz[k] - 1) < 0.01, [m.frequency_hz for m in res.modes]
        assert mac(res.modes[j].shape, truth.shapes[k]) > 0.95
    assert len(res.modes) == 3


def test_flags_and_uncertainty_per_mode():
    rng = np.random.default_rng(12)
    t = stamps(20, 60, rng)
    wn = 2 * np.pi * np.array([2.0, 25.0])
    y = sum(np.exp(-0.01 * w * t) * np.cos(w * t) for w in wn) + rng.normal(0, 0.05, t.size)
    res = identify(t, y[:, None], ["y"])
    assert [round(m.frequency_hz) for m in res.modes] == [2, 25]
    low, high = res.modes
    assert "single_channel" in low.flags and "near_nyquist" not in low.flags
    assert "near_nyquist" in high.flags  # 25 Hz > 0.4 x 60 Hz: may be an alias of 35 Hz
    for md in res.modes:
        assert md.frequency_std_hz == pytest.approx(md.frequency_cov * md.frequency_hz)
        assert 0 < md.damping_std < md.damping_ratio
    doc = res.to_dict()
    assert doc["modes"][1]["flags"] == high.flags and "frequency_std_hz" in doc["modes"][0]


def test_short_record_is_analysed_where_it_holds_enough_cycles():
    """A record of 1.5 s at 1 kHz: 0.2 Hz asked for, analysed from 10 cycles (6.7 Hz) with a warning."""
    rng = np.random.default_rng(13)
    t = np.arange(1500) / 1000.0
    y = np.exp(-0.01 * 2 * np.pi * 32 * t) * np.sin(2 * np.pi * 32 * t) + rng.normal(0, 0.01, t.size)
    res = identify(t, np.column_stack([y, 0.6 * y]), ["a", "b"], ModalParams(freq_min_hz=0.2))
    assert res.params["freq_min_hz"] == pytest.approx(10 / 1.5, rel=1e-3)
    assert any("cycles" in w for w in res.warnings)
    assert len(res.modes) == 1 and res.modes[0].frequency_hz == pytest.approx(32.0, rel=1e-4)
    with pytest.raises(ModalInputError, match="no mode can be identified"):
        identify(t[:15], np.column_stack([y, 0.6 * y])[:15], ["a", "b"])  # 15 ms: 10 cycles need 667 Hz > 475 Hz
