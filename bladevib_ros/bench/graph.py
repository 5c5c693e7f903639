"""Whole live graph at 60 fps 720p: real-time factor, end-to-end latency, CPU and memory.

``bladevib graph`` runs as a subprocess (one process, and ``--processes``) on a
simulated 720p 60 fps session, the player at real time (drops counted) and in
lockstep (sustainable RTF = video time / wall time). A probe node pairs image and
``displacement`` arrivals by header stamp on ``time.monotonic_ns()``: latency (ms).
CPU and RSS from ``/proc``; the offline path on the same session is the baseline.

    python -m bladevib_ros.bench.graph --quick   # 10 s session, writes docs/bench/graph.md
    python -m bladevib_ros.bench.graph           # 30 s session
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bladevib_ros.bench.machine import fmt
from bladevib_ros.bench.soak import NODES, node_pids, rss_mb

SCENE = "ideal"
DURATION_S = {True: 10.0, False: 30.0}  # quick, full
SAMPLE_S = 0.5
IMAGE_TOPIC = "/camera/image_raw/compressed"
DISPLACEMENT_TOPIC = "/displacement"
CASES = [(False, 1.0), (True, 1.0), (False, 0.0), (True, 0.0)]  # (processes, player rate)
CLK_TCK = os.sysconf("SC_CLK_TCK")


# -- pure helpers (tested without DDS) -----------------------------------------------------
def pair_latencies_ms(image_ns: dict[int, int], displacement_ns: dict[int, int]) -> np.ndarray:
    """Per-frame latency [ms] for every stamp that has both arrivals, in stamp order.

    ``image_ns`` and ``displacement_ns`` map a header stamp [ns] to the arrival
    time [ns, monotonic] of the image and of its displacement.
    """
    stamps = sorted(set(image_ns) & set(displacement_ns))
    return np.array([(displacement_ns[s] - image_ns[s]) * 1e-6 for s in stamps], dtype=float)


def frames_published(image_ns: dict[int, int], displacement_ns: dict[int, int]) -> int:
    """Images the player published, as far as the probe can tell: a displacement implies its image.

    The best-effort probe can miss an image it was offered; counting the union of
    stamps keeps ``delivered = displacements / published`` at or below 1.
    """
    return len(set(image_ns) | set(displacement_ns))


def real_time_factor(image_ns: dict[int, int], displacement_ns: dict[int, int]) -> float:
    """Video seconds per wall second over the paired frames.

    ``(last stamp - first stamp) / (displacement arrival of the last - image
    arrival of the first)``; frames the probe missed at either end shorten both
    spans alike.
    """
    stamps = sorted(set(image_ns) & set(displacement_ns))
    if len(stamps) < 2:
        return float("nan")
    wall_ns = displacement_ns[stamps[-1]] - image_ns[stamps[0]]
    return (stamps[-1] - stamps[0]) / wall_ns if wall_ns > 0 else float("nan")


def percentiles_ms(latency_ms: np.ndarray) -> tuple[float, float, float]:
    """(p50, p99, max); NaN for no frames."""
    if latency_ms.size == 0:
        return (float("nan"),) * 3
    return float(np.percentile(latency_ms, 50)), float(np.percentile(latency_ms, 99)), float(latency_ms.max())


def health_counts(line: str) -> dict[str, tuple[int, int]]:
    """node -> (messages, drops) from the graph's health line (graph.GraphResult.summary)."""
    return {name: (int(msgs), int(drops)) for name, msgs, drops in
            re.findall(r"(\w+): (?:alive|exited \S+|dead), (\d+) msgs, (\d+) drops", line)}


def window_usage(samples: list[tuple[int, float, float]], t0_ns: int, t1_ns: int) -> tuple[float, float]:
    """(CPU % of one core, largest RSS MB) of one process over [t0_ns, t1_ns].

    ``samples`` are ``(t_ns, cpu_s, rss_mb)``; CPU % is the CPU-time slope
    between the first and last samples inside the window.
    """
    inside = [s for s in samples if t0_ns <= s[0] <= t1_ns]
    if len(inside) < 2:
        return float("nan"), float("nan")
    (ta, ca, _), (tb, cb, _) = inside[0], inside[-1]
    return 100.0 * (cb - ca) / ((tb - ta) * 1e-9), max(s[2] for s in inside)


# -- measurement ---------------------------------------------------------------------------
def cpu_s(pid: int) -> float | None:
    """utime + stime of a process [s] (proc(5): fields 14, 15 of /proc/PID/stat)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class Probe:
    """A node in its own Context (and thread) timing arrivals of images and displacement by stamp."""

    def __init__(self, bag: Path):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from bladevib_ros.io.bag import SessionBag
        from bladevib_ros.nodes.messages import cdr_stamp_ns, message_class
        from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES

        self._stamp = cdr_stamp_ns
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = Node("bench_probe", context=self.context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)  # never slows a publisher
        with SessionBag(bag) as session:
            topics = {c.topic: message_class(c.msgtype) for c in session.connections}
        topics.update(TOPIC_TYPES)
        self.image_ns: dict[int, int] = {}
        self.displacement_ns: dict[int, int] = {}
        # Every topic the player publishes, so that min_subscribers: 2 makes it wait for the probe too.
        for topic, msg_type in topics.items():
            callback = (lambda raw: self._arrived(self.image_ns, raw)) if topic == IMAGE_TOPIC else (lambda raw: None)
            self.node.create_subscription(msg_type, topic, callback, qos, raw=True)
        from sensor_msgs.msg import PointCloud2

        self.node.create_subscription(PointCloud2, DISPLACEMENT_TOPIC, lambda raw: self._arrived(self.displacement_ns, raw),
                                      qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    def _arrived(self, table: dict[int, int], raw: bytes) -> None:
        table.setdefault(self._stamp(raw), time.monotonic_ns())

    def reset(self) -> None:
        self.image_ns, self.displacement_ns = {}, {}

    def close(self) -> None:
        import rclpy

        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()


@dataclass
class Case:
    processes: bool
    rate: float
    images: int = 0  # published by the player, as seen by the probe (frames_published)
    displacements: int = 0
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rtf: float = float("nan")
    window_s: float = float("nan")
    usage: dict[str, tuple[float, float]] = field(default_factory=dict)  # process -> (CPU %, RSS MB)
    health: str = ""
    wall_s: float = 0.0

    @property
    def graph_cpu_pct(self) -> float:
        """CPU % of one core of the whole graph (every process but the probe) over the playback window."""
        return sum(cpu for name, (cpu, _) in self.usage.items() if name != "bench probe") if self.usage else float("nan")

    @property
    def cpu_ms_per_frame(self) -> float:
        """Graph CPU time per displacement delivered [ms]."""
        return 10.0 * self.graph_cpu_pct * self.window_s / self.displacements if self.displacements else float("nan")

    @property
    def label(self) -> str:
        return f"{'processes' if self.processes else 'one process'}, {'real time' if self.rate else 'lockstep'}"


def ros_env() -> None:
    """Local discovery, a domain of our own unless one is set, the SHM profile for the probe."""
    from bladevib_ros.graph import shm_profile

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(shm_profile()))


def params_file(workdir: Path, rate: float, duration_s: float) -> Path:
    """config/graph.yaml with the player's rate, waiting for the probe, and a modal window that fits the session."""
    import yaml

    from bladevib_ros.paths import config_dir

    params = yaml.safe_load((config_dir() / "graph.yaml").read_text())
    params["/**/bag_player"]["ros__parameters"].update(rate=rate, min_subscribers=2)
    params["/**/modal_identifier"]["ros__parameters"].update(window_s=0.6 * duration_s)  # identify() needs >= 1/freq_min_hz = 5 s
    path = workdir / f"graph_rate{rate:g}.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def run_case(case: Case, bag: Path, params: Path, probe: Probe, timeout_s: float) -> Case:
    """Run ``bladevib graph`` once, sampling /proc; fill ``case`` from the probe and the health line."""
    probe.reset()
    cmd = [sys.executable, "-m", "bladevib_ros.cli", "graph", "--bag", str(bag), "--params", str(params),
           "--duration", f"{timeout_s:g}"] + (["--processes"] if case.processes else [])
    samples: dict[str, list[tuple[int, float, float]]] = {}
    t_start = time.monotonic()
    with tempfile.TemporaryFile("w+") as out:  # not a pipe: node logs must never block on a full pipe
        graph = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
        try:
            while graph.poll() is None:
                pids = {"graph": graph.pid, **(node_pids(graph.pid) if case.processes else {}), "bench probe": os.getpid()}
                for name, pid in pids.items():
                    c, mb = cpu_s(pid), rss_mb(pid)
                    if c is not None and mb is not None:
                        samples.setdefault(name, []).append((time.monotonic_ns(), c, mb))
                time.sleep(SAMPLE_S)
        finally:
            if graph.poll() is None:
                graph.kill()
            graph.wait()
        out.seek(0)
        text = out.read()
    case.wall_s = time.monotonic() - t_start
    case.health = next((ln for ln in text.splitlines() if ln.startswith("graph:")), text.strip()[-300:])
    image_ns, displacement_ns = probe.image_ns, probe.displacement_ns
    case.images, case.displacements = frames_published(image_ns, displacement_ns), len(displacement_ns)
    case.latency_ms = pair_latencies_ms(image_ns, displacement_ns)
    case.rtf = real_time_factor(image_ns, displacement_ns)
    if image_ns and displacement_ns:
        t0, t1 = min(image_ns.values()), max(displacement_ns.values())
        case.window_s = (t1 - t0) * 1e-9
        case.usage = {name: window_usage(s, t0, t1) for name, s in samples.items()}
    return case


def children_cpu_s() -> float:
    """CPU time [s] of this process's finished (waited-for) child processes."""
    t = os.times()
    return t.children_user + t.children_system


def offline(bag: Path, params: Path) -> tuple[int, float, float, float]:
    """(frames, video s, wall s, CPU s) of pipeline.analyze_bag on the session.

    The CPU includes the decoder process that ``analyze_bag`` starts to decode and
    rectify the images (``io.rectified.DecoderWorker``): the live graph's
    ``undistort`` does that work too.
    """
    from bladevib_ros.pipeline import PipelineParams, analyze_bag

    t0, c0, k0 = time.perf_counter(), time.process_time(), children_cpu_s()
    res = analyze_bag(bag, params=PipelineParams.from_file(params))
    wall_s, cpu = time.perf_counter() - t0, time.process_time() - c0 + children_cpu_s() - k0
    stamps = [f.stamp_ns for f in res.tracks]
    return len(stamps), (stamps[-1] - stamps[0]) * 1e-9, wall_s, cpu


def load_line() -> str:
    return "load average " + " ".join(open("/proc/loadavg").read().split()[:3])


def report(cases: list[Case], off: tuple[int, float, float, float], duration_s: float, fps: float, load_before: str,
           load_after: str) -> str:
    frames, video_s, off_wall, off_cpu = off
    off_rtf = video_s / off_wall
    rows = ["| graph, player | images published | displacements | delivered | output [frames/s] | RTF | RTF / offline "
            "| latency p50 [ms] | p99 [ms] | max [ms] | graph CPU [ms/frame] |", "|---" * 11 + "|"]
    for c in cases:
        p50, p99, mx = percentiles_ms(c.latency_ms)
        delivered = c.displacements / c.images if c.images else float("nan")
        rtf = c.rtf if c.rate == 0.0 else float("nan")  # paced: at most 1 by construction, the output rate tells
        cut = " (stopped at the time limit)" if c.health.startswith("graph: duration") else ""
        rows.append(f"| {c.label}{cut} | {c.images} | {c.displacements} | {100 * delivered:.1f} % | "
                    f"{fmt(c.displacements / c.window_s, 1)} | {fmt(rtf, 2)}{'×' if np.isfinite(rtf) else ''} | "
                    f"{fmt(rtf / off_rtf, 2)} | {fmt(p50, 1)} | {fmt(p99, 1)} | {fmt(mx, 1)} | {fmt(c.cpu_ms_per_frame, 1)} |")
    rows.append(f"| offline `analyze_bag` (same run) | {frames} | {frames} | 100 % | {frames / off_wall:.1f} | "
                f"{off_rtf:.2f}× | 1.00 | – | – | – | {1e3 * off_cpu / frames:.1f} |")
    drops = ["| graph, player | " + " | ".join(NODES) + " |", "|---" * (len(NODES) + 1) + "|"]
    for c in cases:
        counts = health_counts(c.health)
        drops.append(f"| {c.label} | " + " | ".join(
            f"{counts[n][0]} / {counts[n][1]}" if n in counts else "?" for n in NODES) + " |")
    usage = ["| graph, player | process | CPU [% of one core] | RSS max [MB] |", "|---|---|---|---|"]
    for c in cases:
        names = [n for n in ("graph", *NODES, "bench probe") if n in c.usage]
        for n in names:
            cpu, mb = c.usage[n]
            what = "graph (all nodes)" if n == "graph" and not c.processes else "graph (monitor)" if n == "graph" else n
            usage.append(f"| {c.label} | {what} | {fmt(cpu, 0)} | {fmt(mb, 0)} |")
        nodes = [c.usage[n] for n in names if n != "bench probe"]
        if c.processes and nodes:
            usage.append(f"| {c.label} | **total of the graph** | {fmt(sum(u[0] for u in nodes), 0)} | "
                         f"{fmt(sum(u[1] for u in nodes), 0)} |")
    health = [f"- {c.label}: `{c.health}` (wall {c.wall_s:.0f} s incl. start-up)" for c in cases]
    return (f"## Whole live graph at {fps:g} fps 1280x720 (`bench/graph.py`)\n\n"
            f"Session `{SCENE}`, {duration_s:g} s ({frames} images, jpeg), the scene's 7 points; "
            "`bladevib graph` (one process) and `bladevib graph --processes` (Fast DDS SHM), player at real time "
            "(`rate: 1.0`) and in lockstep (`rate: 0`, nothing dropped: sustainable RTF). Modal window "
            f"{0.6 * duration_s:g} s so that it identifies during the run. {load_before.capitalize()} before, "
            f"{load_after} after; 2 shared cores.\n\n"
            "RTF (lockstep) = video time / wall time over the frames the probe saw (first image to last displacement); "
            "at real time the player paces the video, so the delivered fraction and the output rate tell. Latency = arrival of the frame's "
            "`displacement` minus arrival of its image at a probe node in the bench process (monotonic clock, "
            "paired by header stamp): queueing included at real time, one frame's whole path in lockstep. "
            "Graph CPU per frame: CPU time of all graph processes over the window / displacements delivered (offline: "
            "`time.process_time` of `analyze_bag`, which also identifies the modes of the whole record once).\n\n"
            + "\n".join(rows) + "\n\nMessages / drops per node (each node's own /diagnostics counters, from the "
            "graph's health line; `bag_player` messages include telemetry):\n\n" + "\n".join(drops)
            + "\n\nCPU and memory over the playback window (`/proc`, sampled every "
            f"{SAMPLE_S:g} s; one process: the whole graph; `--processes`: per node process):\n\n"
            + "\n".join(usage) + "\n\nHealth lines:\n\n" + "\n".join(health) + "\n")


def run(quick: bool = False) -> str:
    from bladevib_ros.sim import ensure_session

    duration_s = DURATION_S[quick]
    ros_env()
    bag = Path(ensure_session(SCENE, duration_s=duration_s))
    import yaml

    fps = float(yaml.safe_load((bag / "scene.yaml").read_text()).get("fps", 60.0))
    load_before = load_line()
    with tempfile.TemporaryDirectory() as tmp:
        params = {rate: params_file(Path(tmp), rate, duration_s) for rate in {r for _, r in CASES}}
        off = offline(bag, params[1.0])
        probe = Probe(bag)
        try:
            cases = [run_case(Case(processes, rate), bag, params[rate], probe, timeout_s=8 * duration_s + 60)
                     for processes, rate in CASES]
        finally:
            probe.close()
    return report(cases, off, duration_s, fps, load_before, load_line())


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("graph", "Whole live graph benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
