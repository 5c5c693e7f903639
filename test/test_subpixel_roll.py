"""Reference-template LK under camera roll (fixed points) and the rigid measurement of a one-sided blade edge."""
import numpy as np
import pytest
from scipy.special import erf

from bladevib_ros.core.subpixel import ReferenceTemplate, _textured_solves

SIZE = (200, 200)  # h, w
CENTRE = np.array([100.0, 100.0])


def blobs(rng, n=14, spread=18.0, offset=(9.0, 7.0)):
    """Gaussian blobs (x, y, amplitude, sigma) gathered off the template centre, like a hatch corner."""
    c = CENTRE + offset + rng.normal(0.0, spread / 2, (n, 2))
    return np.column_stack([c, rng.uniform(0.2, 0.6, n), rng.uniform(1.5, 3.0, n)])


def render(blob, angle_rad=0.0, shift=(0.0, 0.0)):
    """The blobs turned by ``angle_rad`` about CENTRE, then shifted; exact (no resampling)."""
    yy, xx = np.mgrid[0:SIZE[0], 0:SIZE[1]].astype(float)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    img = np.full(SIZE, 0.2)
    for x, y, a, sig in blob:
        dx, dy = x - CENTRE[0], y - CENTRE[1]
        px, py = CENTRE[0] + c * dx - s * dy + shift[0], CENTRE[1] + s * dx + c * dy + shift[1]
        img += a * np.exp(-((xx - px) ** 2 + (yy - py) ** 2) / (2 * sig * sig))
    return img


def test_a_fixed_template_under_roll_measures_its_centre():
    rng = np.random.default_rng(3)
    blob = blobs(rng)
    ref = ReferenceTemplate(render(blob), *CENTRE, 48, 48)
    assert ref.edge_normal is None
    shift = np.array([0.3, -0.2])
    frame = render(blob, np.radians(0.7), shift)
    r = ref.refine(frame, *CENTRE, 1.0, True, 20, 1e-5)
    err = np.hypot(r.x - CENTRE[0] - shift[0], r.y - CENTRE[1] - shift[1])
    # translation and scale only: the roll reads as a shift of the texture's off-centre mass
    ref._solve_t, ref._solve_ts = _textured_solves(ref._set_weight(ref.raw, ref.weight), rotation=False)
    r0 = ref.refine(frame, *CENTRE, 1.0, True, 20, 1e-5)
    err0 = np.hypot(r0.x - CENTRE[0] - shift[0], r0.y - CENTRE[1] - shift[1])
    assert err < 0.015
    assert err0 > 5 * err


def edge_frame(rng, across_px, noise=0.004):
    """A blade (x < edge, its interior shaded with a few soft marks) beside a plain sky, moved by ``across_px``."""
    yy, xx = np.mgrid[0:SIZE[0], 0:SIZE[1]].astype(float)
    u = xx - (CENTRE[0] + across_px)
    blade = 0.35 + 0.0015 * u + 0.03 * np.sin(0.21 * yy + 0.13 * u) + 0.02 * np.cos(0.37 * u)
    cover = 0.5 * (1 - erf(u / (np.sqrt(2) * 0.8)))  # 1 on the blade, 0 in the sky
    return cover * blade + (1 - cover) * 0.6 + rng.normal(0.0, noise, SIZE)


def test_a_one_sided_edge_beside_a_plain_sky_is_measured_rigidly():
    rng = np.random.default_rng(5)
    ref = ReferenceTemplate(edge_frame(rng, 0.0), *CENTRE, 32, 48, one_sided=True)
    assert ref.edge_model is not None and ref._rigid is not None
    truth = 1.5 * np.sin(np.arange(80) * 0.3)
    x, errors, used = CENTRE[0], [], []
    for d in truth:
        r = ref.refine(edge_frame(rng, d), x, CENTRE[1], 1.0, False, 8, 1e-3)
        errors.append(r.x - CENTRE[0] - d)
        used.append(ref._model_offset != (0.0, 0.0))
        x = r.x
    errors = np.array(errors[40:])
    assert ref._rigid is not None and all(used[40:])  # after its probation it measures, and keeps measuring
    assert np.sqrt(np.mean(errors ** 2)) < 0.02
