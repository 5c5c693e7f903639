"""The whole-graph benchmark's bookkeeping (latency pairing by stamp, RTF, health line, /proc usage), without DDS."""
import os

import numpy as np
import pytest

from bladevib_ros.bench.graph import (cpu_s, frames_published, health_counts, pair_latencies_ms, percentiles_ms, real_time_factor,
                                      window_usage)
from bladevib_ros.graph import GraphResult, NodeHealth

FRAME_NS = 16_666_667  # 60 fps


def synthetic(n=120, lost_images=(0, 7), lost_displacements=(50, 51, 119), speed=0.5, seed=3):
    """Images arriving at ``speed`` x real time, each answered after a known latency; some arrivals lost."""
    rng = np.random.default_rng(seed)
    stamps = 1_700_000_000_000_000_000 + np.arange(n) * FRAME_NS
    arrive_ns = 5_000_000_000 + (np.arange(n) * FRAME_NS / speed).astype(np.int64)
    latency_ns = rng.integers(5_000_000, 80_000_000, n)
    image = {int(s): int(a) for k, (s, a) in enumerate(zip(stamps, arrive_ns)) if k not in lost_images}
    disp = {int(s): int(a + d) for k, (s, a, d) in enumerate(zip(stamps, arrive_ns, latency_ns)) if k not in lost_displacements}
    return stamps, arrive_ns, latency_ns, image, disp


def test_latency_pairs_by_stamp_only_frames_with_both_arrivals():
    stamps, _, latency_ns, image, disp = synthetic()
    # Dict insertion order must not matter: shuffle the displacement arrivals.
    disp = dict(sorted(disp.items(), key=lambda kv: -kv[0]))
    got = pair_latencies_ms(image, disp)
    kept = [k for k in range(len(stamps)) if k not in (0, 7, 50, 51, 119)]
    np.testing.assert_allclose(got, latency_ns[kept] * 1e-6, rtol=0, atol=1e-9)


def test_frames_published_counts_images_the_probe_missed_but_that_were_answered():
    stamps, _, _, image, disp = synthetic()  # images 0 and 7 not seen, 0 and 7 answered
    assert len(image) == len(stamps) - 2
    assert frames_published(image, disp) == len(stamps)
    assert frames_published(image, {}) == len(image)


def test_real_time_factor_from_paired_span():
    _, _, latency_ns, image, disp = synthetic(speed=0.5)
    # First paired frame 1, last 118: video span 117 frames, wall span 117 frames / 0.5 + the last latency.
    expected = 117 * FRAME_NS / (117 * FRAME_NS / 0.5 + latency_ns[118])
    assert real_time_factor(image, disp) == pytest.approx(expected, rel=1e-6)
    assert np.isnan(real_time_factor(image, {}))


def test_percentiles():
    p50, p99, mx = percentiles_ms(np.arange(1.0, 101.0))
    assert (p50, mx) == (50.5, 100.0) and 99.0 < p99 < 100.0
    assert all(np.isnan(v) for v in percentiles_ms(np.zeros(0)))


def test_health_counts_reads_the_graph_summary():
    nodes = [NodeHealth("bag_player", alive=False, messages=1101, exit_code=0),
             NodeHealth("tracker", messages=61, drops=165, restarts=1),
             NodeHealth("drift_compensator", alive=False, messages=3, error="boom")]
    line = GraphResult("finished", 12.3, nodes).summary()
    assert health_counts(line) == {"bag_player": (1101, 0), "tracker": (61, 165), "drift_compensator": (3, 0)}


def test_window_usage_uses_samples_inside_the_window():
    # 0.5 s samples of a process using 40 % of a core, RSS growing 1 MB per sample.
    samples = [(int(k * 5e8), 0.2 * k, 100.0 + k) for k in range(20)]
    samples[3] = (samples[3][0], 99.0, 999.0)  # outside the window: ignored
    cpu, rss = window_usage(samples, int(2e9), int(8e9))
    assert cpu == pytest.approx(40.0) and rss == 116.0
    assert all(np.isnan(v) for v in window_usage(samples, int(20e9), int(30e9)))


def test_cpu_s_of_this_process_grows():
    before = cpu_s(os.getpid())
    sum(i * i for i in range(2_000_000))
    assert cpu_s(os.getpid()) > before
    assert cpu_s(2**22 + 12345) is None


def test_live_sessions_and_the_configured_lag():
    """bench/live: a session's points are the scene's 2 fixed ones + evenly spread blade points; the lag a
    frame's displacement has by configuration is the drift compensator's look-ahead + smoothing frames."""
    from bladevib_ros.bench.live import BLADE_SPANS_M, Session, configured_lag_s
    from bladevib_ros.core.drift import DriftParams
    from bladevib_ros.paths import config_dir
    from bladevib_ros.sim.scene import load_scene

    scene = load_scene("ideal", **Session(1920, 1080, 30.0, 20).overrides(8.0))
    spans = scene["points"]["blade_spans_m"]
    assert (scene["width"], scene["height"], scene["fps"], scene["duration_s"]) == (1920, 1080, 30.0, 8.0)
    assert len(spans) + len(scene["points"]["fixed_xy_m"]) == 20 and (spans[0], spans[-1]) == BLADE_SPANS_M
    d = DriftParams()
    assert configured_lag_s(config_dir() / "graph.yaml", 60.0) == pytest.approx(d.telemetry_lead_s + d.smoothing_lag_frames / 60)
