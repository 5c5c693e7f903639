"""Tracking faults in the live undistort -> tracker (-> drift_compensator) pipeline, with known truth.

Frames of a simulated session are altered where the truth says a point is: a
flat patch over it (occlusion), a camera pan that pushes a point out of the
image, or both fixed points covered. Expected: the affected point is flagged
invalid (never a wrong position reported as valid), /diagnostics names it,
the other points are unaffected, and the point is tracked again once visible.
"""
import cv2
import numpy as np
import pytest

from faults import WARN, Pipeline, grey_of, occlude, raw_frame, raw_positions, session, track_errors_px, tracks_xy

pytestmark = pytest.mark.ros

STEP = 3  # every 3rd frame of the 60 fps session: 20 fps keeps the default run short
IDS = ["P1", "P2", "P3", "P4", "P5", "F1", "F2"]


@pytest.fixture
def pipe(ros_context):
    p = Pipeline(ros_context, session(), params={"undistort": {"image_transport": "raw"}})
    try:
        p.send_info()
        yield p
    finally:
        p.close()


def play(p: Pipeline, indices, alter=None) -> list:
    """Send frames ``indices`` (``alter(i, grey) -> grey`` changes pixels); returns their tracks messages."""
    out = []
    for i in indices:
        grey = grey_of(p, i)
        n = len(p.got.tracks)
        assert p.send(raw_frame(p, i, alter(i, grey) if alter else grey), raw=True)
        out.append(p.got.tracks[n])
    return out


def test_point_occluded_for_2s_and_back(pipe):
    """P3 covered by a textured blob for 2 s: never reported valid at a wrong place, named on
    /diagnostics, the other points unaffected, P3 re-acquired at the truth once visible."""
    p = pipe
    frames = list(range(0, len(p.frames()), STEP))
    before, during, after = frames[:12], frames[12:52], frames[52:]  # 40 frames at 20 fps = 2 s
    k = IDS.index("P3")

    def cover(i, grey):
        return occlude(grey, raw_positions(p, i, ["P3"]), half_px=24)

    ok_before = play(p, before)
    hidden = play(p, during, cover)
    p.spin_until(lambda: p.values("tracker").get("lost_ids") == "P3", 2.0, None)
    named = p.values("tracker").get("lost_ids") == "P3" and p.got.status["tracker"].level == WARN
    back = play(p, after)
    err_hidden = track_errors_px(p, hidden)
    assert not (err_hidden[:, k] > 2.0).any(), "P3 reported valid away from its true position"
    others = [j for j in range(len(IDS)) if j != k]
    assert np.isfinite(err_hidden[:, others]).all(), "an occlusion of P3 must not cost another point"
    assert named, f"tracker diagnostics did not name P3: {p.values('tracker')}"
    err_before = track_errors_px(p, ok_before)
    err_back = track_errors_px(p, back[5:])  # re-acquired within 5 frames (0.25 s)
    assert np.isfinite(err_back).all(), "P3 not re-acquired after the occlusion"
    assert np.nanmedian(err_back[:, k]) < max(1.0, 2 * np.nanmedian(err_before[:, k]))


def test_point_leaving_the_image(pipe):
    """The camera tilts: content moves up 120 px over 1 s, holds 0.5 s, comes back. The textured fixed
    point F1 (y = 90 px) leaves the image: flagged invalid, never a valid position outside the image,
    reported on /diagnostics; F2, which stays in view, follows the tilt; F1 is re-acquired after."""
    p = pipe
    frames = list(range(0, len(p.frames()), STEP))[:70]
    shifts = np.concatenate([np.zeros(10), np.linspace(0, 120, 20), np.full(10, 120.0), np.linspace(120, 0, 20),
                             np.zeros(len(frames) - 60)])
    shift_of = dict(zip(frames, shifts))

    def tilt(i, grey):
        m = np.float32([[1, 0, 0], [0, 1, -shift_of[i]]])
        return cv2.warpAffine(grey, m, (grey.shape[1], grey.shape[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)

    msgs, named = [], []
    for i in frames:
        msgs.extend(play(p, [i], tilt))
        if shift_of[i] == 120.0 and not named:  # F1 is out: /diagnostics (1 Hz) must name it
            p.spin_until(lambda: "F1" in p.values("tracker").get("lost_ids", ""), 2.0, None)
            named.append((p.values("tracker").get("lost_ids", ""), p.got.status["tracker"].level))
    valid = np.array([tracks_xy(m)[2] for m in msgs])
    xy = np.array([tracks_xy(m)[1] for m in msgs])
    f1 = IDS.index("F1")
    out = shifts > 90 + 24  # F1's 48 px template entirely above the image
    assert not (valid[:, f1] & (xy[:, f1, 1] < 0)).any(), "a valid F1 position outside the image"
    assert not valid[out, f1].any(), "F1 out of the image must be flagged invalid"
    # (blade points are edge points: along-edge motion is not observable by design, docs/reliability.md)
    assert valid[:, IDS.index("F2")].all()
    err = track_errors_px(p, msgs)  # distance to the un-tilted truth = the tilt for a point that follows it
    assert np.median(np.abs(err[:, IDS.index("F2")] - shifts)) < 1.0
    assert "F1" in named[0][0] and named[0][1] == WARN, f"F1 not reported lost: {named}"
    assert valid[-8:, f1].all(), "F1 not re-acquired once back in view"
    assert np.nanmax(err[-8:, f1]) < 1.0


def drift_pipe(context):
    return Pipeline(context, session(long=True), nodes=("undistort", "tracker", "drift_compensator"),
                    params={"undistort": {"image_transport": "raw"}})


def ground_truth_mm(bag, stamp_ns):
    import csv
    with open(bag / "ground_truth.csv") as f:
        rows = list(csv.reader(f))
    t = np.array([float(r[0]) for r in rows[1:]])
    data = np.array(rows[1:], dtype=float)
    head = rows[0]
    k = int(np.argmin(np.abs(t - stamp_ns * 1e-9)))
    return {h[:-6]: data[k, j] for j, h in enumerate(head) if h.endswith("_dx_mm")}


@pytest.mark.slow  # ~20 s: 9 s of session through three nodes
def test_all_fixed_points_lost_for_5s(ros_context):
    """F1 and F2 covered for 5 s: displacement goes on (telemetry bridges the drift), the outage is
    counted and reported, and after the fixed points return the error is back to its earlier level."""
    from bladevib_ros.nodes.messages import msg_to_displacement

    p = drift_pipe(ros_context)
    try:
        p.send_info()
        step = 4  # 15 fps
        frames = list(range(0, len(p.frames()), step))
        lost = set(frames[20:95])  # 75 frames = 5 s

        def cover(i, grey):
            return occlude(grey, raw_positions(p, i, ["F1", "F2"]), half_px=36) if i in lost else grey

        for i in frames:
            assert p.send(raw_frame(p, i, cover(i, grey_of(p, i))), raw=True), f"no displacement for frame {i}"
        assert len(p.got.displacement) == len(frames)
        status = p.wait_diag("drift_compensator", "fixed_points_lost", 50)
        blade = ["P1", "P2", "P3", "P4", "P5"]
        errs = []
        for m in p.got.displacement:
            d = msg_to_displacement(m, IDS)
            gt = ground_truth_mm(p.bag, d.stamp_ns)
            errs.append([abs(dx - gt[i]) if v else np.nan for i, dx, v in zip(d.ids, d.dx_mm, d.valid)])
        errs = np.array(errs)
        assert errs.shape[1] == len(blade)
        before, after = errs[5:20], errs[110:]
        assert np.isfinite(after).mean() > 0.9
        assert np.nanmedian(after) < max(3 * np.nanmedian(before), 15.0)
        assert status is not None and WARN in p.got.levels["drift_compensator"]
    finally:
        p.close()
