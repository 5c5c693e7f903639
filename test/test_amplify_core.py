"""Motion magnification, stabilisation, video files and animated mode shapes (small frames, no bag)."""
import math
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.core.magnify import (Magnifier, MagnifyParams, magnification_at, riesz,
                                       riesz_multiplier)
from bladevib_ros.core.similarity import Similarity
from bladevib_ros.core.stabilise import affine_of, anchor_windows, stabilise
from bladevib_ros.core.types import PointsConfig, PointSpec, TrackFrame
from bladevib_ros.errors import InputError

FPS = 60.0


def grating_shift(frames: list[np.ndarray], period_px: float) -> np.ndarray:
    """Shift of a vertical grating in each frame from the phase of its centre rows at its own frequency."""
    w = frames[0].shape[1]
    x = np.arange(w // 4, 3 * w // 4)
    phase = np.array([np.angle(np.sum((f[:, x] - f[:, x].mean()) * np.exp(-2j * np.pi * x / period_px))) for f in frames])
    return -(np.unwrap(phase) - phase[0]) * period_px / (2 * np.pi)


def grating_video(motion_px: np.ndarray, period_px: float, shape=(48, 128)) -> list[np.ndarray]:
    x = np.arange(shape[1])[None, :].repeat(shape[0], 0)
    return [(128 + 60 * np.cos(2 * np.pi * (x - d) / period_px)).astype(np.float32) for d in motion_px]


@pytest.mark.parametrize("period_px", [6.0, 8.0, 16.0])
def test_in_band_motion_is_multiplied_by_the_factor_and_slow_motion_is_left(period_px):
    t = np.arange(240) / FPS
    fast = 0.1 * np.sin(2 * np.pi * 3.0 * t)  # the band's centre: sqrt(2 * 4.5) = 3 Hz
    slow = 0.3 * np.sin(2 * np.pi * 0.25 * t)
    params = MagnifyParams((2.0, 4.5), 5.0, FPS)
    mag = Magnifier((48, 128), params)
    out = [m for _, _, m in mag.run(enumerate(grating_video(fast + slow, period_px)))]
    measured = grating_shift(out, period_px)
    late = t >= 2.0  # the filter settled
    # least squares of the measured motion on the two known components
    coef, *_ = np.linalg.lstsq(np.column_stack([fast, slow])[late], measured[late], rcond=None)
    assert coef[0] == pytest.approx(5.0, rel=0.03)
    assert coef[1] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("freq_hz", [2.1, 4.3])
def test_motion_near_the_band_edges_is_magnified_in_phase(freq_hz):
    # a causal band-pass would shift it in time (order 3 at 2.1 Hz for 2-4.5 Hz: about 60 degrees)
    t = np.arange(360) / FPS
    fast = 0.08 * np.sin(2 * np.pi * freq_hz * t + 0.4)
    mag = Magnifier((32, 96), MagnifyParams((2.0, 4.5), 5.0, FPS))
    measured = grating_shift([m for _, _, m in mag.run(enumerate(grating_video(fast, 8.0, (32, 96))))], 8.0)
    error = measured - 5.0 * (fast - fast[0])  # motion from the first frame, in and out
    inner = slice(60, -60)  # the first and last second: the filter knows neither past nor future
    assert np.std(error[inner]) < 0.03 * np.std(5.0 * fast)


def test_a_moving_edge_is_magnified_as_much_as_a_grating():
    from scipy.special import erf

    t = np.arange(300) / FPS
    fast = 0.08 * np.sin(2 * np.pi * 3.0 * t)
    x = np.arange(512)[None, :].repeat(64, 0)
    frames = [(60 + 60 * (1 + erf((x - 256 - d) / math.sqrt(2)))).astype(np.float32) for d in fast]
    mag = Magnifier((64, 512), MagnifyParams((2.0, 4.5), 5.0, FPS))

    def edge_x(f):
        g = np.abs(np.diff(f.mean(axis=0)))[244:268]
        return float(g @ (np.arange(244, 268) + 0.5) / g.sum())

    moved = np.array([edge_x(m) for _, _, m in mag.run(enumerate(frames))])
    gain = np.std(moved[60:-60]) / np.std(fast[60:-60])
    # each band's phase shifted by 4 x its own (instead of the content warped) gave 4.5-4.7 here
    assert gain == pytest.approx(5.0, rel=0.02)


def textured_video(motion_px: np.ndarray, shape=(64, 160)):
    """Frames of a broadband texture moved along x by ``motion_px``, and the shift measured in a frame."""
    import cv2

    base = cv2.GaussianBlur(np.random.default_rng(5).random(shape).astype(np.float32), (0, 0), 1.5)
    spectrum = np.fft.fft2(128 + 60 * base / base.std())
    ikx = 2j * np.pi * np.fft.fftfreq(shape[1])[None, :]

    def shifted(d):  # moved by d px along x (periodic: exact)
        return np.real(np.fft.ifft2(spectrum * np.exp(-ikx * d)))

    def x_shift(image, inner=np.s_[8:-8, 8:-8]):  # Gauss-Newton on image = base(x - d), away from the borders
        d = 0.0
        for _ in range(4):
            ref, gx = shifted(d), np.real(np.fft.ifft2(spectrum * ikx * np.exp(-ikx * d)))
            d -= float(np.sum(gx[inner] * (image - ref)[inner]) / np.sum(gx[inner] ** 2))
        return d

    return [shifted(d).astype(np.float32) for d in motion_px], x_shift


@pytest.mark.parametrize("slow_px, noise_dn", [(0.0, 0.0), (3.0, 0.0), (0.0, 6.0)])
def test_textured_content_moves_n_times_its_in_band_motion(slow_px, noise_dn):
    # broadband texture (what a blade and its background are): shifting each pyramid band's phase moved it
    # 10-20 % short of N x, as a band's frequencies w move by phi / w; a 3 px swing out of the band must not
    # change the gain (the structure leaves the pixels that measured its phase), nor sensor noise (measured
    # with the finest band too, 6 DN (a tenth of the contrast) took 8 % off)
    t = np.arange(300) / FPS
    fast = 0.1 * np.sin(2 * np.pi * 3.0 * t)
    slow = slow_px * np.sin(2 * np.pi * 0.7 * t)
    frames, x_shift = textured_video(fast + slow)
    rng = np.random.default_rng(2)
    frames = [f + rng.normal(0, noise_dn, f.shape).astype(np.float32) for f in frames] if noise_dn else frames
    mag = Magnifier(frames[0].shape, MagnifyParams((2.0, 4.5), 5.0, FPS))
    shift = np.array([x_shift(m) for _, _, m in mag.run(enumerate(frames))])
    late = slice(60, -60)
    coef, *_ = np.linalg.lstsq(np.column_stack([fast, slow, np.ones_like(t)])[late], shift[late], rcond=None)
    assert coef[0] == pytest.approx(5.0, rel=0.03)


def test_motion_shared_with_the_anchors_is_not_magnified():
    # in-band jitter of the whole image (what stabilisation leaves) moves the anchors (fixed points) too
    t = np.arange(300) / FPS
    jitter = 0.05 * np.sin(2 * np.pi * 3.0 * t)
    frames, x_shift = textured_video(jitter)
    anchors = [(24.0, 24.0, 12.0), (136.0, 40.0, 12.0)]
    out = [m for _, _, m in Magnifier(frames[0].shape, MagnifyParams((2.0, 4.5), 5.0, FPS), anchors).run(enumerate(frames))]
    shift = np.array([x_shift(m) for m in out])
    assert np.std(shift[60:-60] - jitter[60:-60]) < 0.05 * np.std(jitter[60:-60])


def test_anchor_windows_take_the_texture_about_a_fixed_point_and_stop_half_way_to_the_blade():
    points = PointsConfig((PointSpec("P1", "blade", 260.0, 64.0, 32, 32), PointSpec("F1", "fixed", 40.0, 64.0, 24, 24),
                           PointSpec("F2", "fixed", 200.0, 100.0, 24, 24)))
    assert anchor_windows(points) == [(40.0, 64.0, 48.0), (200.0, 100.0, 30.0)]  # F2: 60 px from P1


def test_the_stabilisers_jitter_stays_out_of_the_magnification_measured_about_a_sparse_fixed_point():
    # a fixed point on a smooth tower (a few features about it), sensor noise, and the in-band jitter of the
    # whole image that stabilisation leaves: over its template alone the magnifier's measure of the jitter is
    # as noisy as the jitter, and the error is magnified at the blade; over anchor_windows' window, a third of it
    import cv2

    import bladevib_ros.core.magnify as magnify

    shape, rng = (128, 320), np.random.default_rng(3)
    base = np.zeros(shape, np.float32)
    for x, y in [(40, 64)] + [(int(a), int(b)) for a, b in zip(rng.uniform(0, 100, 10), rng.uniform(10, 118, 10))]:
        base[y, x] = 1.0
    base = cv2.GaussianBlur(base, (0, 0), 1.5)
    base[:, :200] /= base[:, :200].max()
    blade = cv2.GaussianBlur(rng.random((shape[0], 120)).astype(np.float32), (0, 0), 1.5)
    base[:, 200:] = blade / (3 * blade.std())
    spectrum, ikx = np.fft.fft2(128 + 60 * base), 2j * np.pi * np.fft.fftfreq(shape[1])[None, :]
    jitter = 0.05 * np.sin(2 * np.pi * 3.0 * np.arange(300) / FPS)
    frames = [(np.real(np.fft.ifft2(spectrum * np.exp(-ikx * d))) + rng.normal(0, 3.0, shape)).astype(np.float32)
              for d in jitter]
    points = PointsConfig((PointSpec("P1", "blade", 260.0, 64.0, 32, 32), PointSpec("F1", "fixed", 40.0, 64.0, 24, 24)))

    def magnified_at_blade(anchors):  # the magnification's displacement over 64 x 64 px about P1
        seen, real = [], magnify.warp

        def spy(frame, dx, dy):
            seen.append(float(dx[32:96, 228:292].mean()))
            return real(frame, dx, dy)

        magnify.warp = spy
        try:
            list(Magnifier(shape, MagnifyParams((2.0, 4.5), 5.0, FPS), anchors).run(enumerate(frames)))
        finally:
            magnify.warp = real
        return np.std(seen[60:-60])

    unanchored = 4.0 * np.std(jitter[60:-60])
    assert magnified_at_blade(anchor_windows(points)) < 0.2 * unanchored
    assert magnified_at_blade([(40.0, 64.0, 12.0)]) > 0.25 * unanchored  # the template alone: what it improves


def test_a_flickering_light_is_not_magnified_into_motion():
    from scipy import signal

    t = np.arange(360) / FPS
    slow = 1.5 * np.sin(2 * np.pi * 0.25 * t)  # out of the band
    contrast = 1 + 0.3 * np.sin(2 * np.pi * 3.0 * t)  # in the band
    x = np.arange(96)[None, :].repeat(32, 0)
    frames = [(128 + 60 * c * np.cos(2 * np.pi * (x - d) / 8.0)).astype(np.float32) for d, c in zip(slow, contrast)]
    mag = Magnifier((32, 96), MagnifyParams((2.0, 4.5), 5.0, FPS))
    measured = grating_shift([m for _, _, m in mag.run(enumerate(frames))], 8.0)
    in_band = signal.sosfiltfilt(signal.butter(4, (2.0, 4.5), "bandpass", fs=FPS, output="sos"), measured)
    # weighted by each frame's own amplitude, the phase gave 0.97 px of in-band motion here
    assert np.std(in_band[60:-60]) < 0.01
    assert np.std(measured[60:-60]) / np.std(slow[60:-60]) == pytest.approx(1.0, abs=0.02)


def test_block_filtfilt_is_sosfiltfilt_away_from_the_ends():
    from scipy import signal

    from bladevib_ros.core.zero_phase import BlockFiltFilt

    sos = MagnifyParams((3.5, 6.5), 5.0, FPS).sos()
    x = np.cumsum(np.random.default_rng(1).normal(size=(700, 4)), axis=0)
    filt = BlockFiltFilt(sos, (1, 4))
    out = [z for v in x for z in filt.push(v[None])] + filt.flush()
    assert len(out) == len(x) and filt.block + filt.pad < len(x) // 2
    z, ref = np.array(out)[:, 0], signal.sosfiltfilt(sos, x, axis=0)
    mid = slice(filt.pad, -filt.pad)
    assert np.std(z[mid] - ref[mid]) < 0.005 * np.std(ref[mid])


def test_factor_one_returns_the_frames():
    frames = grating_video(0.2 * np.sin(np.arange(30) / 3.0), 8.0)
    mag = Magnifier((48, 128), MagnifyParams((2.0, 4.5), 1.0, FPS))
    out = list(mag.run(enumerate(frames)))
    assert [k for k, _, _ in out] == list(range(len(frames)))
    for f, (_, _, m) in zip(frames, out):
        assert np.abs(m - f).max() < 1e-3


def test_riesz_is_a_quadrature_pair():
    x = np.arange(64)[None, :].repeat(32, 0)
    band = np.cos(2 * np.pi * x / 8).astype(np.float32)
    r1, r2 = riesz(band, riesz_multiplier(band.shape))
    assert np.abs(r1 + np.sin(2 * np.pi * x / 8)).max() < 1e-4  # the quadrature pair along x (this sign: I + i R)
    assert np.abs(r2).max() < 1e-4


@pytest.mark.parametrize("band", [(4.0, 9.0), (0.5, 1.0), (12.0, 28.0)])
def test_response_is_the_factor_over_the_band_and_one_beyond_the_transitions(band):
    params = MagnifyParams(band, 10.0, FPS)
    inside = np.linspace(*band, 50)
    assert magnification_at(params, inside) == pytest.approx(10.0, rel=0.005)
    r = params.transition
    outside = np.r_[np.linspace(0.01, band[0] / r, 20), np.linspace(band[1] * r, FPS / 2, 20)]
    assert magnification_at(params, outside[outside < FPS / 2]) == pytest.approx(1.0, abs=0.005 * 9)


@pytest.mark.parametrize("band, factor", [((0.0, 3.0), 5.0), ((3.0, 2.0), 5.0), ((2.0, 31.0), 5.0), ((2.0, 3.0), 0.5)])
def test_bad_settings_are_input_errors(band, factor):
    with pytest.raises(InputError):
        MagnifyParams(band, factor, FPS)


def _points(fixed: int) -> PointsConfig:
    pts = [PointSpec("P1", "blade", 50.0, 40.0, 16, 16)] + [PointSpec(f"F{k + 1}", "fixed", 20.0 + 60 * k, 80.0, 16, 16)
                                                         for k in range(fixed)]
    return PointsConfig(tuple(pts), measure_axis="x", reference_length_mm=100.0)


def test_stabilise_maps_the_fixed_points_onto_the_first_frame_and_holds_through_a_loss():
    points = _points(2)
    ref = np.array([[p.x, p.y] for p in points.points])
    truth = Similarity(1.02, math.radians(0.5), 3.0, -2.0, (50.0, 80.0))
    moved = Similarity.identity()
    tracks = []
    for k in range(3):
        # frame k's points are the reference moved by truth^-1 (so truth maps them back)
        a = truth.scale * np.exp(1j * truth.angle_rad)
        z = (ref[:, 0] - 50) + 1j * (ref[:, 1] - 80) - complex(truth.tx_px, truth.ty_px)
        src = z / a + complex(50, 80) if k else ref[:, 0] + 1j * ref[:, 1]
        valid = np.array([True, k != 2, k != 2])
        tracks.append(TrackFrame(k * 10, src.real, src.imag, np.ones(3), np.ones(3), valid))
    st = stabilise(tracks, points)
    assert st.fixed_points == 2 and st.held == 1
    m = st.warps[10]
    src = np.column_stack([tracks[1].x, tracks[1].y])
    mapped = src @ m[:, :2].T + m[:, 2]
    assert np.abs(mapped - ref).max() < 1e-9  # every point: the warp is the similarity itself
    assert np.array_equal(st.warps[20], st.warps[10])
    assert np.allclose(affine_of(moved), np.hstack([np.eye(2), np.zeros((2, 1))]))


def test_stabilise_without_fixed_points_is_the_identity():
    tracks = [TrackFrame(k, np.array([50.0]), np.array([40.0]), np.ones(1), np.ones(1), np.ones(1, bool)) for k in range(2)]
    st = stabilise(tracks, _points(0))
    assert st.fixed_points == 0 and all(np.allclose(m, np.hstack([np.eye(2), np.zeros((2, 1))])) for m in st.warps.values())


def test_mp4_round_trip_keeps_frames_rate_and_sub_pixel_motion(tmp_path):
    from bladevib_ros.io.video import Mp4Writer, read_video, video_fps, write_webp

    shift = 0.3 * np.sin(np.arange(40) / 4.0)
    frames = [np.clip(f, 0, 255).astype(np.uint8) for f in grating_video(shift, 16.0, (64, 96))]
    with Mp4Writer(tmp_path / "v.mp4", 29.97, 96, 64) as w:
        for f in frames:
            w.write(f)
    back = [g for _, g in read_video(tmp_path / "v.mp4")]
    assert len(back) == 40 and back[0].shape == (64, 96)
    assert video_fps(tmp_path / "v.mp4") == pytest.approx(29.97, abs=1e-3)
    measured = grating_shift([b.astype(float) for b in back], 16.0)
    gain = float(measured @ shift / (shift @ shift))
    assert gain == pytest.approx(1.0, abs=0.02)
    assert np.std(measured - gain * shift) < 0.03
    stamps = [s for s, _ in read_video(tmp_path / "v.mp4", fps=500.0)]
    assert stamps[1] == 2_000_000
    write_webp(tmp_path / "p.webp", frames[:10], 10.0)
    assert (tmp_path / "p.webp").read_bytes()[8:12] == b"WEBP"


def test_mode_shapes_are_animated_svg_without_network():
    from bladevib_ros.report.modeshapes import mode_shapes_html

    points = PointsConfig((PointSpec("P1", "blade", 50.0, 20.0, 16, 16), PointSpec("P2", "blade", 52.0, 60.0, 16, 16),
                           PointSpec("F1", "fixed", 10.0, 80.0, 16, 16)), measure_axis="x")
    modal = {"modes": [{"frequency_hz": 2.5, "damping_ratio": 0.012, "frequency_std_hz": 0.01, "damping_std": 0.002,
                        "shape": {"P1": 1.0, "P2": 0.4}, "flags": []},
                       {"frequency_hz": 11.0, "damping_ratio": 0.02, "shape": {"P1": 1.0, "P2": -0.8}, "flags": ["weak"]}]}
    page = mode_shapes_html(np.full((100, 120), 90, np.uint8), points, modal)
    assert page.count("<svg") == 2 and page.count("<animate") == 2 * 3
    assert "2.500 ± 0.010 Hz" in page and "ζ 1.20 ± 0.20 %" in page and "(weak)" in page
    assert 'href="http' not in page and "<script" not in page
    assert mode_shapes_html(np.zeros((10, 10), np.uint8), points, {"modes": []}) == ""


def test_mode_band_is_the_identified_frequency_plus_minus_15_percent_or_3_sigma():
    from bladevib_ros.commands.amplify import mode_band

    modal = {"modes": [{"frequency_hz": 2.0, "frequency_std_hz": 0.01}, {"frequency_hz": 10.0, "frequency_std_hz": 1.0}]}
    assert mode_band(modal, 1) == pytest.approx((1.7, 2.3))
    assert mode_band(modal, 2) == pytest.approx((7.0, 13.0))
    with pytest.raises(InputError, match="2 mode"):
        mode_band(modal, 3)


def test_stabilise_low_passes_rotation_and_scale_but_not_translation():
    points = _points(2)
    rng = np.random.default_rng(0)
    t = np.arange(300) / FPS
    drift = 2.0 * np.sin(2 * np.pi * 5.0 * t)  # a fast translation: kept as measured
    tracks = [TrackFrame(int(k * 1e9 / FPS), np.array([50.0, 20.0, 80.0]) + d + rng.normal(0, 0.01, 3),
                         np.array([40.0, 80.0, 80.0]) + rng.normal(0, 0.01, 3), np.ones(3), np.ones(3), np.ones(3, bool))
              for k, d in enumerate(drift)]
    raw, slow = stabilise(tracks, points), stabilise(tracks, points, slow_hz=(2.0, 3.2), fps=FPS)
    angle = {name: np.array([math.atan2(m[1, 0], m[0, 0]) for m in st.warps.values()]) for name, st in
             (("raw", raw), ("slow", slow))}
    assert np.std(angle["slow"]) < 0.5 * np.std(angle["raw"])  # the fixed points' noise over 60 px
    shift = np.array([m[0, 2] + m[0, 0] * 50 + m[0, 1] * 80 - 50 for m in slow.warps.values()])  # at the pivot
    assert np.std(shift + drift) < 0.02


def test_stabilise_keeps_the_cameras_roll_below_the_pass_edge():
    # a hard-mounted camera's roll jitter at 1.5 Hz, under a low-pass flat to 2 Hz: the fixed points stay put
    # (an order-2 low-pass at 2 Hz took a quarter of it off: the fixed points swung by 0.25 x 0.01 rad x 30 px)
    points = _points(2)
    rng = np.random.default_rng(1)
    t = np.arange(600) / FPS
    roll = 0.01 * np.sin(2 * np.pi * 1.5 * t)
    ref = np.array([[p.x, p.y] for p in points.points])
    c = ref[1:].mean(axis=0)
    tracks = []
    for k, a in enumerate(roll):
        z = ((ref[:, 0] - c[0]) + 1j * (ref[:, 1] - c[1])) * np.exp(-1j * a) + complex(*c)
        tracks.append(TrackFrame(int(k * 1e9 / FPS), z.real + rng.normal(0, 0.005, 3), z.imag + rng.normal(0, 0.005, 3),
                                 np.ones(3), np.ones(3), np.ones(3, bool)))
    st = stabilise(tracks, points, slow_hz=(2.0, 3.2), fps=FPS)
    resid = [np.column_stack([tr.x[1:], tr.y[1:]]) @ st.warps[tr.stamp_ns][:, :2].T + st.warps[tr.stamp_ns][:, 2] - ref[1:]
             for tr in tracks]
    lever_px = np.hypot(*(ref[1:] - c).T).mean()
    assert np.sqrt(np.mean(np.square(resid))) < 0.03 * 0.01 * lever_px
    angle = np.array([math.atan2(m[1, 0], m[0, 0]) for m in st.warps.values()])
    assert np.std(angle - roll) < 0.03 * np.std(roll)


def test_warp_is_the_cubic_spline_interpolation_at_p_minus_d_near_and_far_and_at_the_edges():
    from scipy import ndimage

    from bladevib_ros.core.spline_warp import warp

    rng = np.random.default_rng(4)
    image = (128 + 60 * rng.random((70, 150))).astype(np.float32)
    ys, xs = np.mgrid[0:70, 0:150]
    dx = (0.9 * np.sin(xs / 11.0) * np.cos(ys / 7.0)).astype(np.float32)
    dy = (0.8 * np.cos(xs / 6.0)).astype(np.float32)
    dx[30:40, 60:70] = 2.7  # beyond 1 px: the general path
    dx[:, :10] = 0.0  # not moved: left as it is
    dy[:, :10] = 0.0
    ref = ndimage.map_coordinates(ndimage.spline_filter(image, 3, output=np.float64, mode="mirror"),
                                  [ys - dy, xs - dx], order=3, prefilter=False, mode="mirror")
    out = warp(image, dx, dy)
    assert np.abs(out - ref).max() < 1e-3  # of a 60 DN texture
    assert np.array_equal(out[:, :10], image[:, :10])


def test_warp_of_an_affine_drift_of_pixels_is_the_spline_at_the_inverse_map():
    # stabilisation: a similarity several px from the identity (tiles with their own integer shift)
    from scipy import ndimage

    from bladevib_ros.core.spline_warp import affine_shift, warp

    image = (128 + 60 * np.random.default_rng(6).random((96, 200))).astype(np.float32)
    sim = affine_of(Similarity(1.004, 0.02, 7.3, -4.6, (100.0, 48.0)))
    dx, dy = affine_shift(sim, image.shape)
    inv = np.vstack([sim, [0, 0, 1]])
    ys, xs = np.mgrid[0:96, 0:200].astype(float)
    src = np.linalg.inv(inv) @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    assert np.allclose(src[0].reshape(xs.shape), xs - dx, atol=1e-4)
    ref = ndimage.map_coordinates(ndimage.spline_filter(image, 3, output=np.float64, mode="mirror"),
                                  [ys - dy, xs - dx], order=3, prefilter=False, mode="mirror")
    assert np.abs(warp(image, dx, dy) - ref).max() < 1e-3


HARDMOUNT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dev_sessions" / "dev_hardmount_ambient"


@pytest.mark.slow  # ~30 s on the loaded 2 cores: 150 frames decoded, encoded, decoded and tracked twice
@pytest.mark.skipif(not HARDMOUNT.is_dir(), reason="../shared/data/dev_sessions absent")
def test_the_default_encoding_keeps_a_faint_edges_track(tmp_path):
    # P4 of dev_hardmount_ambient: a faint blade edge against the sky, where x264's quantisation at crf 8 moved
    # its track by 0.29 px sd against the decoded frames
    from dataclasses import replace

    from bladevib_ros.io.bag import FrameStats
    from bladevib_ros.commands.amplify import grey_scale
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.rectified import worker_frames
    from bladevib_ros.io.video import Mp4Writer, read_video
    from bladevib_ros.pipeline import PipelineParams, PipelineStats, track_frames

    points = load_points(HARDMOUNT / "points.yaml")
    points = replace(points, points=(points.points[points.index("P4")],))
    decoded = worker_frames(HARDMOUNT, FrameStats())
    # the 16-bit rectified frames rounded to 8 bits as the command rounds them: what the encoder is given
    frames = [(stamp, np.clip(grey_scale(grey) + 0.5, 0, 255).astype(np.uint8)) for _, (stamp, grey) in zip(range(150), decoded)]
    decoded.close()
    with Mp4Writer(tmp_path / "v.mp4", 60.0, frames[0][1].shape[1], frames[0][1].shape[0]) as w:
        for _, grey in frames:
            w.write(grey)
    back = [(frames[k][0], g) for k, (_, g) in enumerate(read_video(tmp_path / "v.mp4"))]

    def x_px(video):
        return np.array([tr.x[0] for tr in track_frames(iter(video), points, PipelineParams.from_file().tracker,
                                                          PipelineStats())])

    assert np.std(x_px(back) - x_px(frames)) < 0.03
