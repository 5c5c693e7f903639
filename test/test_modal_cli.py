"""``bladevib modal SIGNALS.csv`` end to end (interfaces §4)."""
import json
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.cli import main
from bladevib_ros.io.tables import write_table
from bladevib_ros.sim.modal_records import cantilever, free_decay, stamps


@pytest.fixture
def signals(tmp_path):
    rng = np.random.default_rng(21)
    truth = cantilever(5, 1.2, (0.01, 0.02))
    t = stamps(24, 60, rng, jitter_s=0.001, drop_fraction=0.03)
    Y, _ = free_decay(truth, t, 30.0, 0.2, rng)
    Y[rng.random(Y.shape) < 0.02] = np.nan  # empty cells
    path = tmp_path / "displacement.csv"
    cols = [f"{c}_d{a}_mm" for c in truth.channels for a in "xy"]
    vals = np.column_stack([v for k in range(5) for v in (Y[:, k], 0.01 * rng.normal(size=t.size))])
    write_table(path, t, cols, vals)
    return path, truth


def test_modal_command_writes_modal_json(signals, tmp_path, capsys):
    path, truth = signals
    out = tmp_path / "modal.json"
    assert main(["modal", str(path), "--axis", "x", "--window", "10", "--hop", "5", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    f = [m["frequency_hz"] for m in doc["modes"]]
    assert len(f) == 2 and np.allclose(f, truth.freq_hz, rtol=1e-3)
    assert list(doc["modes"][0]["shape"]) == truth.channels
    assert max(abs(v) for v in doc["modes"][1]["shape"].values()) == pytest.approx(1.0)
    assert len(doc["windows"]) == 3 and doc["sampling"]["n_dropped_frames"] > 0
    assert "dropped frames" in capsys.readouterr().out


def test_modal_command_baseline_alarm_and_exclusion(signals, tmp_path, capsys):
    path, truth = signals
    base = tmp_path / "base.json"
    assert main(["modal", str(path), "--axis", "x", "--out", str(base)]) == 0
    doc = json.loads(base.read_text())
    for m in doc["modes"]:
        m["frequency_hz"] *= 1.04
    base.write_text(json.dumps(doc))
    out = tmp_path / "now.json"
    assert main(["modal", str(path), "--axis", "x", "--out", str(out), "--baseline", str(base),
                 "--exclude-hz", f"{truth.freq_hz[1]:.3f}"]) == 0
    now = json.loads(out.read_text())
    assert now["alarm"] and len(now["modes"]) == 1
    assert now["modes"][0]["baseline"]["shift_pct"] == pytest.approx(100 * (1 / 1.04 - 1), abs=1e-6)
    assert "ALARM" in capsys.readouterr().out


@pytest.mark.parametrize("argv, text", [
    (["modal", "/nonexistent.csv"], "not found"),
    (["modal", "{bad}", "--exclude-hz", "a,b"], "exclude-hz"),
    (["modal", "{bad}", "--axis", "y", "--baseline", "/nonexistent.json"], "not found"),
])
def test_modal_command_bad_input_exits_2(signals, argv, text, capsys):
    argv = [a.replace("{bad}", str(signals[0])) for a in argv]
    assert main(argv) == 2
    assert text in capsys.readouterr().err


def _fuzz_records():
    """Bad and odd records a user may hand to ``bladevib modal``: (name, t, Y, extra argv)."""
    rng = np.random.default_rng(99)
    t = np.arange(600) / 60.0
    sine = np.sin(2 * np.pi * 3.1 * t) * np.exp(-0.05 * t)
    two = np.column_stack([sine, 0.5 * sine + 0.01 * rng.normal(size=t.size)])
    gappy = two.copy()
    for s in range(20, 600, 90):
        gappy[s:s + 30] = np.nan  # NaN runs
    half = two.copy()
    half[100:500] = np.nan
    irregular = np.sort(rng.uniform(0, 10, 600))
    shuffled = rng.permutation(t.size)
    return [
        ("constant", t, np.ones((600, 3)), []),
        ("zeros", t, np.zeros((600, 2)), []),
        ("all NaN", t, np.full((600, 2), np.nan), []),
        ("a NaN channel", t, np.column_stack([sine, np.full(600, np.nan)]), []),
        ("one channel", t, sine[:, None], []),
        ("20 samples", t[:20], two[:20], []),
        ("5 samples", t[:5], two[:5], []),
        ("1 sample", t[:1], two[:1], []),
        ("no rows", t[:0], two[:0], []),
        ("NaN runs", t, gappy, []),
        ("80 % missing in the middle", t, half, []),
        ("irregular stamps", irregular, np.column_stack([np.sin(2 * np.pi * 3.1 * irregular)] * 2), []),
        ("duplicate stamps", np.repeat(t[::2], 2), two, []),
        ("reversed stamps", t[::-1], two, []),
        ("shuffled stamps", t[shuffled], two[shuffled], []),
        ("two distinct stamps", np.repeat([0.0, 1.0], 300), two, []),
        ("unix-time stamps", t + 1.7e9, two, []),
        ("huge offset", t, 1e9 + two, []),
        ("huge values", t, 1e300 * two, []),
        ("tiny values", t, 1e-300 * two, []),
        ("inf cells", t, np.where(rng.random(two.shape) < 0.05, np.inf, two), []),
        ("white noise", t, rng.normal(size=(600, 3)), []),
        ("an impulse", t, np.where(np.arange(600)[:, None] == 300, 1.0, 0.0) * np.ones((1, 2)), []),
        ("a step", t, (t[:, None] > 5) * np.ones((1, 2)), []),
        ("a ramp", t, t[:, None] * np.ones((1, 2)), []),
        ("square wave", t, np.sign(np.sin(2 * np.pi * 2 * t))[:, None] * np.ones((1, 2)), []),
        ("quantised", t, np.round(3 * two), []),
        ("at Nyquist", t, ((-1.0) ** np.arange(600))[:, None] * np.ones((1, 2)), []),
        ("slower than the record", t, np.sin(2 * np.pi * 0.01 * t)[:, None] * np.ones((1, 2)), []),
        ("identical channels", t, np.column_stack([sine] * 4), []),
        ("10 samples over 1000 s", np.linspace(0, 1000, 10), rng.normal(size=(10, 2)), []),
        ("1 MHz", np.arange(2000) / 1e6, rng.normal(size=(2000, 2)), []),
        ("60 channels", t[:100], rng.normal(size=(100, 60)), []),
        ("band above Nyquist", t, two, ["--band", "40", "50"]),
        ("band below the record", t, two, ["--band", "0.01", "0.05"]),
        ("window longer than the record", t, two, ["--window", "100"]),
        ("window of 0.05 s", t, two, ["--window", "0.05"]),
    ]


@pytest.mark.filterwarnings("error")  # a stray RuntimeWarning is a bug too (it would print on stderr)
@pytest.mark.parametrize("name, t, Y, extra", _fuzz_records(), ids=[r[0] for r in _fuzz_records()])
def test_fuzzed_records_never_crash(name, t, Y, extra, tmp_path, capsys):
    """Exit 0 with a modal.json, or exit 2 with one line: never an internal error (exit 1)."""
    path = tmp_path / "signals.csv"
    cols = [f"c{j}" for j in range(Y.shape[1])]
    rows = [",".join(["t", *cols])] + [",".join(repr(float(v)) if not np.isnan(v) else "" for v in (ti, *yi))
                                       for ti, yi in zip(t, Y)]
    path.write_text("\n".join(rows) + "\n")  # repr: huge, tiny and inf cells as they are
    out = tmp_path / "modal.json"
    code = main(["modal", str(path), "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert code in (0, 2), err
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("bladevib modal: error: ")
    else:
        doc = json.loads(out.read_text())
        assert all(isinstance(m["flags"], list) for m in doc["modes"])


SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BEAM = SHARED / "ladisk_imac2019_beam"  # real records, MIT (ladisk); read in place, not copied


def _modes_hz(out):
    return np.array([m["frequency_hz"] for m in json.loads(out.read_text())["modes"]])


@pytest.mark.skipif(not (BEAM / "displacements_lk.npy").is_file(), reason="../shared/data/ladisk_imac2019_beam absent")
def test_real_beam_camera_at_15000_fps(tmp_path, capsys):
    """15 camera points, 0.25 s at 15 000 fps: no refusal, the bending modes 696 / 1898 Hz within 0.05 %;
    the third (3668 Hz), dead within ~0.05 s of the impact, from the leading quarter only and flagged so."""
    from bladevib_ros.bench.modal import beam_camera_csv

    path = beam_camera_csv(tmp_path / "beam.csv")
    out = tmp_path / "modal.json"
    assert main(["modal", str(path), "--out", str(out)]) == 0
    f = _modes_hz(out)
    for ref in (696.0, 1898.0):
        assert np.min(np.abs(f / ref - 1)) <= 5e-4, f
    doc = json.loads(out.read_text())
    low = [m for m in doc["modes"] if m["frequency_hz"] < 100]  # suspension motion, < 20 cycles in 0.25 s
    assert all("few_cycles" in m["flags"] for m in low)
    assert doc["params"]["freq_min_hz"] == pytest.approx(40.0, rel=1e-3)  # 10 cycles in 0.25 s
    third = [m for m in doc["modes"] if abs(m["frequency_hz"] / 3668.0 - 1) <= 5e-4]
    assert len(third) == 1 and {"weak", "leading_window"} <= set(third[0]["flags"]), doc["modes"]
    assert third[0]["false_alarm"] <= 0.01
    assert [m for m in doc["modes"] if "leading_window" in m["flags"]] == third  # nothing else from the onset test


@pytest.mark.slow
@pytest.mark.skipif(not (BEAM / "acceleration.lvm").is_file(), reason="../shared/data/ladisk_imac2019_beam absent")
def test_real_beam_accelerometer_at_50_khz(tmp_path):
    """The same beam's accelerometer (.lvm, decimal comma, 50 kHz, 1 s): 695.6 / 1897.9 / 3670.8 Hz within 0.05 %."""
    from bladevib_ros.bench.modal import beam_accelerometer_csv

    path = beam_accelerometer_csv(tmp_path / "accel.csv")
    out = tmp_path / "modal.json"
    assert main(["modal", str(path), "--out", str(out)]) == 0
    f = _modes_hz(out)
    for ref in (695.6, 1897.9, 3670.8):
        assert np.min(np.abs(f / ref - 1)) <= 5e-4, f


DEV = SHARED / "dev_sessions"


@pytest.mark.skipif(not DEV.is_dir(), reason="../shared/data/dev_sessions absent")
@pytest.mark.parametrize("session, excitation", [("dev_hardmount_ambient", "ambient"),
                                                 ("dev_illumination_clutter", "mixed")])
def test_independent_sessions_exact_displacement(session, excitation, tmp_path):
    """The modal layer alone on sessions rendered outside the project (exact displacement): every
    mode reported. Measured: ambient 18 s -0.97 / -0.38 / -0.51 % (Au's c.o.v. at the true damping
    0.70 / 0.49 / 0.38 %: within 1.5 of it), free decay + weak ambient 12 s +0.03 / -0.12 / +0.05 %."""
    import yaml

    from bladevib_ros.core.identification import au_cov

    truth = yaml.safe_load((DEV / session / "scene.yaml").read_text())["truth"]["modes"]
    out = tmp_path / "modal.json"
    assert main(["modal", str(DEV / session / "ground_truth.csv"), "--axis", "x", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["excitation"] == excitation and len(doc["modes"]) == len(truth)
    for m, tm in zip(doc["modes"], truth):
        f, z = tm["frequency_hz"], tm["damping_ratio"]
        tol = 1.5 * au_cov(f, z, doc["duration_s"])[0] if excitation == "ambient" else 1.5e-3
        assert abs(m["frequency_hz"] / f - 1) <= tol
        assert m["frequency_std_hz"] > 0 and m["damping_std"] > 0


FORK = SHARED / "tuning_fork_64hz_500fps"


@pytest.mark.slow
@pytest.mark.skipif(not FORK.is_dir(), reason="../shared/data/tuning_fork_64hz_500fps absent")
def test_real_tuning_fork_video_tracked_then_identified(tmp_path):
    """A real 3.5 s, 500 fps clip (MIT): ``bladevib track`` then ``bladevib modal``, no band given:
    64.041 Hz (damped-sine reference) within 0.05 %, a free decay, no other mode (it was refused as too short)."""
    from bladevib_ros.bench.modal import VIDEOS, SHARED_DATA, video_signals

    name, video, roi, fps, ref = VIDEOS[0]
    sig = video_signals(SHARED_DATA / video, SHARED_DATA / roi, fps, tmp_path)
    out = tmp_path / "modal.json"
    assert main(["modal", str(sig), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["excitation"] == "free_decay" and len(doc["modes"]) == 1
    assert abs(doc["modes"][0]["frequency_hz"] / ref - 1) <= 5e-4


def test_segments_spread_enters_the_uncertainty_of_a_long_record(tmp_path):
    """A 5.00 Hz mode that moves to 5.10 Hz half-way: the whole record's own uncertainty (Au's floor,
    model-order scatter, < 0.02 Hz) hides that; the spread of its four segments (~5.0, 5.0, 5.1, 5.1 Hz) must show in
    ``frequency_std_hz``. A stationary record keeps ~Au's floor. A short record is not split."""
    from bladevib_ros.core.modal import identify
    from bladevib_ros.sim.modal_records import ModalTruth, ambient

    rng = np.random.default_rng(3)
    shapes = np.array([[0.3, 0.6, 1.0]])
    t = stamps(240, 60, rng, jitter_s=0.0005)
    half = t < 120
    Y = np.empty((t.size, 3))
    for sel, f in ((half, 5.00), (~half, 5.10)):
        Y[sel] = ambient(ModalTruth(np.array([f]), np.array([0.01]), shapes, ["a", "b", "c"]), t[sel], 0.02, rng)
    for name, Yr in (("moved", Y), ("steady", ambient(ModalTruth(np.array([5.0]), np.array([0.01]), shapes,
                                                                   ["a", "b", "c"]), t, 0.02, rng))):
        path, out = tmp_path / f"{name}.csv", tmp_path / f"{name}.json"
        write_table(path, t, ["a", "b", "c"], Yr)
        assert main(["modal", str(path), "--out", str(out)]) == 0
        doc = json.loads(out.read_text())
        assert doc["params"]["segments"] == 4
        md = min(doc["modes"], key=lambda m: abs(m["frequency_hz"] - 5.05))
        assert abs(md["frequency_hz"] - 5.05) < 0.06
        own = min(identify(t, Yr, ["a", "b", "c"]).modes, key=lambda m: abs(m.frequency_hz - 5.05))
        assert own.frequency_std_hz < 0.02  # the whole record alone: Au's floor, model-order scatter
        if name == "moved":
            assert md["frequency_std_hz"] > max(0.02, 1.5 * own.frequency_std_hz) and md["window_std_hz"] > 0.04
        else:
            assert md["frequency_std_hz"] <= 1.5 * own.frequency_std_hz
        assert md["frequency_std_hz"] == pytest.approx(md["frequency_cov"] * md["frequency_hz"])
    short = tmp_path / "short.csv"
    write_table(short, t[t < 12], ["a", "b", "c"], Y[t < 12])  # 15 cycles per 3 s segment: not split
    assert main(["modal", str(short), "--out", str(tmp_path / "short.json")]) == 0
    assert "segments" not in json.loads((tmp_path / "short.json").read_text())["params"]
