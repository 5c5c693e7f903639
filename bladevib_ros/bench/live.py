"""The live graph against the offline path on the same frames, in the same run: 720p and 1080p, 3-20 points.

Per session the offline path runs first, then ``bladevib graph`` (one process and
``--processes``) with the player at real time, measured as in
:mod:`bladevib_ros.bench.graph`: delivered fraction, drops per node, latency p50/p99
and p99 beyond the configured lag (``telemetry_lead_s`` + ``smoothing_lag_frames`` / fps),
CPU per delivered frame and its ratio to the offline CPU per frame.

    python -m bladevib_ros.bench.live --quick   # writes docs/bench/live.md
    bladevib bench --only live
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bladevib_ros.bench.graph import Case, Probe, load_line, offline, params_file, percentiles_ms, ros_env, run_case
from bladevib_ros.bench.machine import fmt
from bladevib_ros.bench.soak import NODES

SCENE = "ideal"
DURATION_S = {True: 8.0, False: 20.0}  # quick, full
BLADE_SPANS_M = (8.2, 12.0)  # first and last blade point along the leading edge (the scene's)


@dataclass(frozen=True)
class Session:
    width: int
    height: int
    fps: float
    points: int  # blade points + the scene's 2 fixed points

    @property
    def label(self) -> str:
        return f"{self.height}p {self.fps:g} fps, {self.points} points"

    def overrides(self, duration_s: float) -> dict:
        spans = [round(float(s), 3) for s in np.linspace(*BLADE_SPANS_M, self.points - 2)]
        return {"duration_s": duration_s, "width": self.width, "height": self.height, "fps": self.fps,
                "points": {"blade_spans_m": spans}}


S720 = Session(1280, 720, 60.0, 7)
# (session, processes): the target cases first, then the number of points
CASES = [(S720, False), (S720, True), (Session(1920, 1080, 30.0, 20), False), (Session(1920, 1080, 30.0, 20), True),
         (Session(1280, 720, 60.0, 3), False), (Session(1280, 720, 60.0, 20), False)]


def configured_lag_s(params: Path, fps: float) -> float:
    """How late a frame's displacement comes out by configuration: telemetry look-ahead + smoothing lag."""
    from bladevib_ros.pipeline import PipelineParams

    drift = PipelineParams.from_file(params).drift
    return drift.telemetry_lead_s + drift.smoothing_lag_frames / fps


def node_cpu_ms(case: Case, node: str) -> float:
    """CPU time per delivered frame [ms] of one node process (``--processes``)."""
    if node not in case.usage or not case.displacements:
        return float("nan")
    return 10.0 * case.usage[node][0] * case.window_s / case.displacements


def report(rows: list[tuple[Session, Case, tuple, float]], duration_s: float, load_before: str, load_after: str) -> str:
    from bladevib_ros.bench.graph import health_counts

    table = ["| session | graph | delivered | drops (undistort / tracker / drift) | latency p50 [ms] | p99 [ms] "
             "| lag [ms] | p99 beyond lag [ms] | graph CPU [ms/frame] | offline CPU [ms/frame] | live / offline |",
             "|---" * 11 + "|"]
    per_node = ["| session | " + " | ".join(NODES) + " | offline |", "|---" * (len(NODES) + 2) + "|"]
    for session, case, off, lag_s in rows:
        frames, _, _, off_cpu_s = off
        off_ms = 1e3 * off_cpu_s / frames
        p50, p99, _ = percentiles_ms(case.latency_ms)
        delivered = case.displacements / case.images if case.images else float("nan")
        counts = health_counts(case.health)
        drops = " / ".join(str(counts[n][1]) if n in counts else "?" for n in ("undistort", "tracker", "drift_compensator"))
        graph = "processes" if case.processes else "one process"
        table.append(f"| {session.label} | {graph} | {case.displacements}/{case.images} = {fmt(100 * delivered, 1)} % | "
                     f"{drops} | {fmt(p50, 0)} | {fmt(p99, 0)} | {1e3 * lag_s:.0f} | {fmt(p99 - 1e3 * lag_s, 0)} | "
                     f"{fmt(case.cpu_ms_per_frame, 1)} | {off_ms:.1f} | {fmt(case.cpu_ms_per_frame / off_ms, 2)} |")
        if case.processes:
            per_node.append(f"| {session.label} | " + " | ".join(fmt(node_cpu_ms(case, n), 1) for n in NODES)
                            + f" | {off_ms:.1f} |")
    health = [f"- {s.label}, {'processes' if c.processes else 'one process'}: `{c.health}`" for s, c, _, _ in rows]
    return (f"## Live graph at real time vs the offline path (`bench/live.py`)\n\n"
            f"Sessions `{SCENE}` ({duration_s:g} s, jpeg), the player at real time (`rate: 1.0`); the offline "
            "path on the same session just before, in the same run. {} before, {} after; 2 shared cores.\n\n"
            .format(load_before.capitalize(), load_after)
            + "Delivered = displacements / images published (as the probe saw them); drops are the nodes' own counters "
              "(a frame pushed out of a node's queue of 5 when it is behind; the newest are kept). Lag = the drift "
              "compensator's configured delay (telemetry look-ahead + smoothing lag frames / fps). CPU per frame = "
              "CPU time of all graph processes over the playback window / displacements delivered (what the nodes "
              "spent on frames they dropped is in it); offline = CPU of `analyze_bag` and its decoder process / "
              "frames. A graph that cannot keep up (load) drops most frames; lockstep CPU per frame, every frame "
              "through every node: `bench/graph_profile.py`.\n\n"
            + "\n".join(table) + "\n\nCPU per delivered frame of each node process (`--processes`, `/proc`) [ms]:\n\n"
            + "\n".join(per_node) + "\n\nHealth lines:\n\n" + "\n".join(health) + "\n")


def run(quick: bool = False) -> str:
    from bladevib_ros.sim import ensure_session

    duration_s = DURATION_S[quick]
    ros_env()
    load_before = load_line()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        params = params_file(Path(tmp), 1.0, duration_s)
        offline_of: dict[Session, tuple] = {}
        probe = None  # one for all sessions: they have the same topics
        try:
            for session, processes in CASES:
                bag = Path(ensure_session(SCENE, **session.overrides(duration_s)))
                if session not in offline_of:
                    offline_of[session] = offline(bag, params)
                probe = probe or Probe(bag)
                case = run_case(Case(processes, 1.0), bag, params, probe, timeout_s=8 * duration_s + 60)
                rows.append((session, case, offline_of[session], configured_lag_s(params, session.fps)))
        finally:
            if probe is not None:
                probe.close()
    return report(rows, duration_s, load_before, load_line())


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("live", "Live graph vs offline, same frames, same run", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
