"""bench/tracking and bench/dev_truth helpers: the ρ and R² error budgets, the exact-translation fit of the pyidi frames, the
fixed points' share of a drift compensation's error, and the --only option."""
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from bladevib_ros.bench import tracking
from bladevib_ros.bench.dev_truth import blade_signal_px, fixed_point_transfer
from bladevib_ros.bench.tracking import fourier_shift, fourier_translation_fit, r2_budget_px, rho_budget_px

SUBPIXEL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "subpixel_synthetic"


def test_rho_budget_is_the_error_sd_that_gives_the_target_correlation():
    rng = np.random.default_rng(1)
    s = 0.35 * np.sqrt(2) * np.sin(np.linspace(0, 400 * np.pi, 200_000))  # sd 0.35 px
    e = rng.normal(0.0, rho_budget_px(s.std(), 0.998), s.size)
    assert rho_budget_px(0.35, 0.998) == pytest.approx(0.35 * 0.0633, rel=1e-3)
    assert np.corrcoef(s, s + e)[0, 1] == pytest.approx(0.998, abs=2e-4)


def test_r2_budget_is_the_error_rms_offset_included_that_gives_the_target_r2():
    rng = np.random.default_rng(2)
    s = 0.35 * np.sqrt(2) * np.sin(np.linspace(0, 400 * np.pi, 200_000))  # sd 0.35 px
    rms = r2_budget_px(s.std(), 0.995)
    assert rms == pytest.approx(0.35 * np.sqrt(0.005), rel=1e-3)
    offset = 0.6 * rms  # an offset spends the budget as the sd does: 0.6² + 0.8² = 1
    e = offset + rng.normal(0.0, 0.8 * rms, s.size)
    assert 1.0 - np.sum(e ** 2) / np.sum((s - s.mean()) ** 2) == pytest.approx(0.995, abs=2e-4)
    # the same error without its offset would meet rho's budget with room to spare: R² is the stricter here
    assert np.corrcoef(s, s + e)[0, 1] > 0.998


def _band_limited(rng, shape):
    keep = (np.abs(np.fft.fftfreq(shape[0]))[:, None] < 0.3) & (np.abs(np.fft.fftfreq(shape[1]))[None, :] < 0.3)
    return np.real(np.fft.ifft2(np.fft.fft2(rng.normal(0, 1, shape)) * keep))


def test_fourier_translation_fit_recovers_an_exact_shift_and_flags_other_changes():
    rng = np.random.default_rng(2)
    first = _band_limited(rng, (64, 96))
    moved = fourier_shift(first, 0.037, -0.021)
    changed = moved + 0.05 * _band_limited(rng, first.shape)  # not a translation of the first
    shifts, misfit = fourier_translation_fit(first, [first, moved, changed])
    assert np.allclose(shifts[1], [0.037, -0.021], atol=1e-6) and misfit[1] < 1e-4
    assert np.isnan(misfit[0]) and misfit[2] > 0.3


def _session(tmp: Path, n: int) -> Path:
    """A minimal independent-renderer session: camera at rest, blade P1 moved by 1 mm per frame along x."""
    k = [[1000.0, 0.0, 640.0, 0.0], [0.0, 1000.0, 360.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    pts = [{"id": "P1", "role": "blade", "x": 500.0, "y": 300.0}, {"id": "F1", "role": "fixed", "x": 700.0, "y": 200.0},
           {"id": "F2", "role": "fixed", "x": 700.0, "y": 600.0}]
    (tmp / "scene.yaml").write_text(yaml.safe_dump({"turbine": {"distance_m": 10.0}, "truth": {
        "camera": {"P": k}, "points": pts, "mm_per_px_at_blade_t0": 10.0}}))
    t = np.arange(n) / 60.0
    cam = np.column_stack([t] + [np.zeros(n)] * 6)
    np.savetxt(tmp / "camera_truth.csv", cam, delimiter=",", comments="",
               header="t,cam_x_m,cam_y_m,cam_z_m,rot_x_deg,rot_y_deg,rot_z_deg")
    np.savetxt(tmp / "ground_truth.csv", np.column_stack([t, np.arange(n) * 1.0, np.zeros(n)]), delimiter=",",
               comments="", header="t,P1_dx_mm,P1_dy_mm")
    return tmp


def test_fixed_point_transfer_is_the_similarity_error_at_the_blade_point(tmp_path):
    n = 5
    session = _session(tmp_path, n)
    ids = ["P1", "F1", "F2"]
    # tracked: P1 where its truth is, F1 exact, F2 0.1 px too far right from frame 1 on; frame 3 has F1 invalid
    frames = []
    for k in range(n):
        x = np.array([500.0 + 0.1 * k, 700.0, 700.0 + (0.1 if k else 0.0)])
        frames.append(SimpleNamespace(x=x, y=np.array([300.0, 200.0, 600.0]), valid=np.array([True, k != 3, True])))
    normal = np.array([[1.0, 0.0], [np.nan, np.nan], [np.nan, np.nan]])
    part = fixed_point_transfer(session, frames, ids, ["F1", "F2"], normal)
    # F1 fixed, F2 right by 0.1: a rotation about F1 by -0.1/400 rad (image y down) and no scale change to first
    # order; at P1, 200 px left of and 100 px below F1, it moves x by +0.1 * 100 / 400
    assert part.keys() == {"P1"} and len(part["P1"]) == n - 1  # frame 3 left out
    assert np.allclose(part["P1"][1:], 0.1 * 100 / 400, atol=2e-4) and part["P1"][0] == pytest.approx(0.0, abs=1e-9)
    signal = blade_signal_px(session, ids)
    assert signal.keys() == {"P1"} and np.allclose(signal["P1"], 0.1 * np.arange(n))


def test_only_rejects_an_unknown_section(capsys):
    with pytest.raises(SystemExit) as exc:
        tracking.main(["--only", "pyidi,nope"])
    assert exc.value.code == 2 and "unknown section nope" in capsys.readouterr().err


@pytest.mark.skipif(not SUBPIXEL.is_dir(), reason="../shared/data/subpixel_synthetic not beside the repo")
def test_only_pyidi_writes_that_section_alone(tmp_path, capsys):
    out = tmp_path / "t.md"
    assert tracking.main(["--only", "pyidi", "--out", str(out)]) == 0
    text = out.read_text()
    assert "--only pyidi" in text and "## pyidi synthetic" in text and "## Speed" not in text
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ")}
    fourier = [c.strip() for c in rows["exact Fourier translation of frame 0, least squares, whole image"].split("|")]
    assert 0.004 < float(fourier[2]) < 0.008 and 0.88 < float(fourier[4]) < 0.95  # misses the truth: not a shift
