"""``bladevib modal SIGNALS.csv`` end to end (interfaces §4)."""
import json

import numpy as np
import pytest

from bladevib_ros.bench.modal import cantilever, free_decay, stamps
from bladevib_ros.cli import main
from bladevib_ros.io.tables import write_table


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
