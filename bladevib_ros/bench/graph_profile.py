"""Where the one-process graph's CPU goes: per node and callback, the executor, the middleware threads.

The graph runs in this process on the 720p 60 fps ``ideal`` session, in lockstep and at real time.
Each executor callback and each :class:`~bladevib_ros.nodes.inbox.Inbox` hand-over is
timed with the thread's CPU clock, exclusive of nested callbacks; executor = main
thread minus callbacks, other threads = process minus main thread. The offline path
on the same session, in the same run, is the baseline.

    python -m bladevib_ros.bench.graph_profile --quick   # writes docs/bench/graph_profile.md
"""
from __future__ import annotations

import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

from bladevib_ros.bench.graph import SCENE, load_line, offline, params_file, ros_env

DURATION_S = {True: 10.0, False: 30.0}
RATES = {0.0: "Lockstep: every frame through every node (player rate 0)",
         1.0: "Real time: the player at the camera's rate, frames dropped when behind (counted)"}


class CallbackClock:
    """Thread CPU time per (node, callback), exclusive of the timed callbacks nested inside."""

    def __init__(self):
        self.cpu_s: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self._nested: list[float] = []  # CPU of the callbacks nested in each open one

    def wrap(self, key: tuple[str, str], callback):
        def timed(*args):
            t0 = time.thread_time()
            self._nested.append(0.0)
            try:
                return callback(*args)
            finally:
                spent, nested = time.thread_time() - t0, self._nested.pop()
                self.cpu_s[key] += spent - nested
                self.calls[key] += 1
                if self._nested:
                    self._nested[-1] += spent
        return timed

    def instrument(self, name: str, node) -> None:
        from bladevib_ros.nodes.inbox import Inbox

        for sub in node.subscriptions:
            sub.callback = self.wrap((name, f"message {sub.topic_name}"), sub.callback)
        for timer in node.timers:
            timer.callback = self.wrap((name, f"timer {getattr(timer.callback, '__name__', '?')}"), timer.callback)
        for guard in node.guards:
            guard.callback = self.wrap((name, "inbox turn"), guard.callback)
        for value in vars(node).values():
            for inbox in value if isinstance(value, list) else [value]:
                if isinstance(inbox, Inbox):
                    inbox._handle = self.wrap((name, f"frame {inbox.topic_name}"), inbox._handle)


def profile(bag: Path, params: Path, frames: int, off_ms: float) -> tuple[list[str], str, float]:
    """One in-process run of the graph on ``bag``: (table rows, health line, graph / offline CPU per frame)."""
    from bladevib_ros.graph import GraphSpec, InProcessGraph

    points = {n: {"points_file": str(bag / "points.yaml")} for n in ("tracker", "drift_compensator", "modal_identifier")}
    graph = InProcessGraph(GraphSpec(params, overrides={"bag_player": {"bag": str(bag), "min_subscribers": 1}, **points}))
    clock = CallbackClock()
    for name, node in graph.nodes.items():
        clock.instrument(name, node)
    main0, cpu0 = time.thread_time(), time.process_time()
    result = graph.run(threading.Event())
    main_s, cpu_s = time.thread_time() - main0, time.process_time() - cpu0
    delivered = next((h.messages for h in result.nodes if h.name == "modal_identifier"), 0) or frames
    per_frame = lambda s: 1e3 * s / delivered  # noqa: E731
    callbacks_s = sum(clock.cpu_s.values())
    rows = ["| node | callback | CPU [ms/frame] | calls |", "|---|---|---|---|"]
    for key in sorted(clock.cpu_s, key=clock.cpu_s.get, reverse=True):
        if per_frame(clock.cpu_s[key]) >= 0.005:
            rows.append(f"| {key[0]} | {key[1]} | {per_frame(clock.cpu_s[key]):.3f} | {clock.calls[key]} |")
    rows += [f"| **executor** | wait set, dispatch (main thread − callbacks) | {per_frame(main_s - callbacks_s):.2f} | |",
             f"| **other threads** | Fast DDS delivery, OpenCV's thread pool (process − main thread) | "
             f"{per_frame(cpu_s - main_s):.2f} | |",
             f"| **graph** | all | {per_frame(cpu_s):.2f} | {delivered} frames |",
             f"| **offline** | `analyze_bag` + its decoder process, same frames, same run | {off_ms:.2f} | {frames} frames |"]
    return rows, result.summary(), per_frame(cpu_s) / off_ms


def run(quick: bool = False) -> str:
    from bladevib_ros.sim import ensure_session

    duration_s = DURATION_S[quick]
    ros_env()
    bag = Path(ensure_session(SCENE, duration_s=duration_s))
    load_before = load_line()
    sections = []
    with tempfile.TemporaryDirectory() as tmp:
        params = {rate: params_file(Path(tmp), rate, duration_s) for rate in RATES}
        frames, _, _, off_cpu_s = offline(bag, params[0.0])
        for rate, what in RATES.items():
            rows, health, ratio = profile(bag, params[rate], frames, 1e3 * off_cpu_s / frames)
            sections.append(f"### {what}\n\n`result`: `{health}`.\n\n" + "\n".join(rows)
                            + f"\n\nGraph / offline CPU per frame: **{ratio:.2f}**.\n")
    return (f"## Where the one-process graph's CPU goes (`bench/graph_profile.py`)\n\n"
            f"Session `{SCENE}` {duration_s:g} s, 1280x720 60 fps, 7 points. {load_before.capitalize()} before, "
            f"{load_line()} after; 2 shared cores. Thread CPU per callback, exclusive of nested ones, per frame "
            "delivered (at real time what the nodes spent on the frames they dropped is in it).\n\n"
            + "\n".join(sections))


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("graph_profile", "One-process graph CPU per node and callback", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
