"""bench/sim: the render-speed row times a real session render."""
from bladevib_ros.bench.sim import render_row


def test_render_row_times_a_rendered_session():
    cells = [c.strip() for c in render_row("ideal", 0.5).strip("|").split("|")]
    scene, frames, ms_each, rest_s, fps, minute = cells
    assert scene == "ideal" and 27 <= int(frames) <= 30  # the scene drops a few frames, as a camera does
    assert float(ms_each) > 0 and float(rest_s) >= 0 and float(fps) > 0
    projected_s = float(minute.split()[0])
    # fps is printed to 0.1 and the projection to 1 s: the projection lies within those roundings
    assert 3600 / (float(fps) + 0.05) - 0.5 <= projected_s <= 3600 / (float(fps) - 0.05) + 0.5
    assert minute.split()[1] in ("(meets)", "(MISSES)")
