"""core.point_proposal on synthetic frames: a bending bar over a textured static scene that drifts."""
import cv2
import numpy as np
import pytest

from bladevib_ros.core.point_proposal import propose_points

W, H, N = 640, 400, 40


def _frames(axis="x"):
    rng = np.random.default_rng(3)
    scene = cv2.GaussianBlur(rng.uniform(60, 200, (H + 80, W + 80)).astype(np.float32), (0, 0), 6)
    scene = cv2.normalize(scene, None, 70, 190, cv2.NORM_MINMAX)
    for _ in range(60):  # dark dots: corners for the layers and fixed points
        x, y = rng.integers(50, W + 30), rng.integers(50, H + 30)
        cv2.circle(scene, (int(x), int(y)), 3, 20, -1)
    frames = []
    for k in range(N):
        t = k / 30.0
        dx, dy = 3.0 * np.sin(0.7 * t), 2.0 * t  # the drone's drift
        m = np.float32([[1, 0, 40 - dx], [0, 1, 40 - dy]])
        img = cv2.warpAffine(scene, m, (W, H), flags=cv2.INTER_CUBIC)
        # the blade: a bright bar from the top (root) to y = 350 (tip), deflected 3 px at the tip
        ys = np.arange(H, dtype=np.float32)
        shape = np.clip(ys / 350.0, 0, 1) ** 2
        d = 3.0 * np.sin(2 * np.pi * 2.1 * t) * shape
        xs = np.arange(W, dtype=np.float32)
        if axis == "x":
            centre = 420 + dx * 0 + d[:, None] - dx
            inside = np.abs(xs[None, :] - centre) < 18
            inside &= (ys[:, None] < 350 - dy)
        else:  # the bar lies along x and bends along y
            centre = 200 + np.clip(xs / 500.0, 0, 1)[None, :] ** 2 * 3.0 * np.sin(2 * np.pi * 2.1 * t) - dy
            inside = (np.abs(ys[:, None] - centre) < 18) & (xs[None, :] < 500 - dx)
        img = np.where(inside, 235.0, img)
        frames.append(np.clip(cv2.GaussianBlur(img, (0, 0), 0.8) + rng.normal(0, 0.5, img.shape), 0, 255).astype(np.uint8))
    return frames


@pytest.mark.parametrize("axis", ["x", "y"])
def test_blade_and_fixed_points(axis):
    prop = propose_points(_frames(axis))
    cfg = prop.points
    assert cfg.measure_axis == axis
    assert len(cfg.blade) >= 3 and len(cfg.fixed) == 2
    for p in cfg.blade:  # on the bar's edges (half width 18 px), where it moves
        if axis == "x":
            assert abs(abs(p.x - 420) - 18) < 4 and p.y > 100, p
        else:
            assert abs(abs(p.y - 200) - 18) < 4 and p.x > 120, p
    for p in cfg.fixed:  # on the static scene, clear of the bar (half width 18 px, a template beyond its tip)
        on_bar = (abs(p.x - 420) < 42 and p.y < 390) if axis == "x" else (abs(p.y - 200) < 42 and p.x < 540)
        assert not on_bar, p
    f1, f2 = ([p.x, p.y] for p in cfg.fixed)
    assert np.hypot(*np.subtract(f1, f2)) > 144
    assert 2.0 < prop.drift_px < 6.0


def _textured_bar_frames():
    """As ``_frames("x")``, with 40 dark dots on the bar's lower part moving with it: corners enough to form a
    layer of their own (as a textured blade's do), which must not be taken for a rigid one."""
    rng = np.random.default_rng(3)
    dots = np.column_stack([rng.uniform(-12, 12, 40), rng.uniform(120, 330, 40)])  # (across, down) the bar
    yy, xx = np.mgrid[-5:6, -5:6]
    out = []
    for k, img in enumerate(_frames("x")):
        t = k / 30.0
        bend = 3.0 * np.sin(2 * np.pi * 2.1 * t) * np.clip(dots[:, 1] / 350.0, 0, 1) ** 2
        im = img.astype(np.float32)
        for (u, v), b in zip(dots, bend):
            x = 420 + u + b - 3.0 * np.sin(0.7 * t)
            iy, ix = int(v), int(x)
            im[iy - 5:iy + 6, ix - 5:ix + 6] -= 150 * np.exp(-((ix + xx - x) ** 2 + (iy + yy - v) ** 2) / 4.5)
        out.append(np.clip(im, 0, 255).astype(np.uint8))
    return out


def test_a_textured_blade_is_no_rigid_layer():
    prop = propose_points(_textured_bar_frames())
    cfg = prop.points
    assert prop.layers == 2  # the scene's and the bar's dots
    assert len(cfg.blade) >= 3 and len(cfg.fixed) == 2
    for p in cfg.blade:  # on the bar: its edges or its dots
        assert abs(p.x - 420) < 22 and p.y > 100, p
    for p in cfg.fixed:
        assert not (abs(p.x - 420) < 42 and p.y < 390), p


def test_nothing_moves():
    frames = [_frames()[0]] * 10
    with pytest.raises(ValueError):
        propose_points(frames)
