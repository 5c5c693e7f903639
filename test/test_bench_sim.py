"""bench/sim: the render-speed row times a real session render."""
from bladevib_ros.bench.sim import render_row


def test_render_row_times_a_rendered_session():
    cells = [c.strip() for c in render_row("ideal", 0.5).strip("|").split("|")]
    scene, frames, ms_each, rest_s, fps, minute = cells
    assert scene == "ideal" and 27 <= int(frames) <= 30  # the scene drops a few frames, as a camera does
    assert float(ms_each) > 0 and float(rest_s) >= 0 and float(fps) > 0
    projected_s = float(minute.split()[0])
    assert abs(projected_s - 3600 / float(fps)) <= 1 and minute.split()[1] in ("(meets)", "(MISSES)")
