"""Process faults: signals while recording, disk full while recording, a node killed and restarted.

The nodes run as their console scripts would (``main()`` in a subprocess with
``--ros-args``); the test process publishes and listens over real DDS.
"""
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.io.bag import SessionBag

pytestmark = pytest.mark.ros

IMAGE_TOPIC = "/camera/image_raw"


def node_process(name: str, *params: str, preexec_fn=None, env=None) -> subprocess.Popen:
    code = f"import sys; from bladevib_ros.nodes.{name} import main; sys.exit(main())"
    args = [sys.executable, "-c", code, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env or dict(os.environ), preexec_fn=preexec_fn)


class Publisher:
    """Numbered 64x48 mono8 images (frame_id = sequence number), reliable, + a /diagnostics listener."""

    def __init__(self, context, width=64, height=48):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import Image

        self.node = Node("camera_driver", context=context)
        self.pub = self.node.create_publisher(Image, IMAGE_TOPIC, 100)
        self.status = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.n = 0
        self.width, self.height = width, height

    def _on_diag(self, msg):
        for s in msg.status:
            self.status[s.name] = s

    def values(self, name):
        s = self.status.get(name)
        return {kv.key: kv.value for kv in s.values} if s else {}

    def publish(self, count: int, period_s: float = 0.005) -> None:
        from sensor_msgs.msg import Image

        for _ in range(count):
            msg = Image(height=self.height, width=self.width, encoding="mono8", step=self.width,
                        data=bytes([self.n % 256]) * (self.width * self.height))
            msg.header.frame_id = str(self.n)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + self.n // 100, (self.n % 100) * 10_000_000
            self.pub.publish(msg)
            self.n += 1
            self.spin(period_s)

    def spin(self, seconds, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if until is not None and until():
                return True
            self.ex.spin_once(timeout_sec=0.005)
        return until is None or until()

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()


def recorded_sequence(bag: Path) -> list[int]:
    """frame_id numbers of the recorded images, read with rosbags."""
    with SessionBag(bag) as b:
        return [int(b.deserialize(raw, conn.msgtype).header.frame_id) for _, _, raw, conn in b.messages([IMAGE_TOPIC])]


def mcap_sequence(bag: Path) -> list[int]:
    """The same, read with the official mcap + mcap_ros2 readers (summary and footer required)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None
        return [int(m.header.frame_id) for _, _, _, m in reader.iter_decoded_messages(topics=[IMAGE_TOPIC])]


def start_recorder(pub: Publisher, out: Path, preexec_fn=None) -> subprocess.Popen:
    proc = node_process("bag_recorder", f"output:={out}", f"topics:=['{IMAGE_TOPIC}']", "discovery_period_s:=0.1",
                        preexec_fn=preexec_fn)
    # wait until it subscribed (it only subscribes once the topic has a publisher)
    assert pub.spin(20.0, lambda: pub.pub.get_subscription_count() > 0), "recorder never subscribed"
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_recording(ros_context, tmp_path, sig):
    pub = Publisher(ros_context)
    out = tmp_path / "rec"
    proc = start_recorder(pub, out)
    try:
        pub.publish(300)
        pub.spin(0.3)
        proc.send_signal(sig)
        pub.publish(20)  # still coming while it stops
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.close()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    seq = recorded_sequence(out)
    assert seq[0] == 0 and seq == list(range(seq[0], seq[-1] + 1)), "messages missing inside the recording"
    assert seq[-1] >= 299, "messages published before the signal are missing"
    assert mcap_sequence(out) == seq


def record_until_disk_full(ros_context, out: Path):
    """Record 160x120 images under a 5 MB file size limit (RLIMIT_FSIZE: writes fail with EFBIG, as
    with ENOSPC; Python ignores SIGXFSZ). rosbags writes 1 MB mcap chunks: ~4 reach the disk."""
    limit = 5_000_000

    def limit_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    pub = Publisher(ros_context, width=160, height=120)
    proc = start_recorder(pub, out, preexec_fn=limit_files)
    try:
        pub.publish(400)
        pub.spin(5.0, lambda: int(pub.values("bag_recorder").get("write_errors", 0)) >= 1)
        status = pub.status.get("bag_recorder")
        alive = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.close()
    return status, alive, proc.returncode, err


def test_disk_full_while_recording(ros_context, tmp_path):
    """ERROR on /diagnostics with the message, the node keeps running and exits cleanly."""
    status, alive, code, err = record_until_disk_full(ros_context, tmp_path / "rec")
    assert status is not None and status.level == b"\x02" and "failed" in status.message, status
    assert alive, "the recorder died on a full disk"
    assert code == 0 and "Traceback" not in err


def test_disk_full_keeps_earlier_data(ros_context, tmp_path):
    out = tmp_path / "rec"
    record_until_disk_full(ros_context, out)
    seq = recorded_sequence(out)
    assert len(seq) >= 100 and seq == list(range(seq[0], seq[-1] + 1))


@pytest.mark.slow  # ~11 s: two node processes started twice
def test_node_killed_and_restarted(ros_context, tmp_path):
    """undistort and drift_compensator-free chain: undistort and tracker as processes; the tracker is
    killed (SIGKILL) and started again: undistort carries on, the new tracker tracks again."""
    from sensor_msgs.msg import PointCloud2

    from bladevib_ros.nodes.common import SENSOR_QOS
    from faults import Pipeline, session

    bag = session()
    p = Pipeline(ros_context, bag, nodes=())  # only the driver: the nodes are processes
    tracks = []
    p.driver.create_subscription(PointCloud2, "tracks", tracks.append, SENSOR_QOS)
    undistort = node_process("undistort")
    tracker = node_process("tracker", f"points_file:={bag / 'points.yaml'}")
    procs = [undistort, tracker]
    try:
        assert p.spin_until(lambda: p.driver.count_publishers("tracks") and p.pub_jpeg.get_subscription_count(), 30.0)
        for _ in range(3):
            p.send_info()
        for i in range(10):
            p.pub_jpeg.publish(p.frame(i))
            p.spin_until(lambda: len(tracks) > i, 3.0, None)
        n_before = len(tracks)
        assert n_before >= 8
        tracker.kill()
        tracker.wait(5)
        for i in range(10, 20):  # undistort must keep running while the tracker is gone
            p.pub_jpeg.publish(p.frame(i))
            p.spin_for(0.05)
        assert undistort.poll() is None
        tracker = node_process("tracker", f"points_file:={bag / 'points.yaml'}")
        procs.append(tracker)
        assert p.spin_until(lambda: p.driver.count_publishers("tracks"), 30.0, None)
        n = len(tracks)
        for i in range(20, 40):
            p.pub_jpeg.publish(p.frame(i))
            p.spin_until(lambda: len(tracks) > n, 3.0, None)
            n = len(tracks)
        assert len(tracks) - n_before >= 15, "the restarted tracker did not resume"
        assert p.spin_until(lambda: int(p.values("undistort").get("frames_out", 0)) >= 35, 3.0, None), p.values("undistort")
        assert undistort.poll() is None
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                proc.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
        p.close()


def twenty_points(bag: Path, out: Path) -> Path:
    """The session's 7 points plus 13 more on a grid inside the image (20 points, as in the issue)."""
    import yaml

    from faults import points_yaml

    doc = yaml.safe_load((bag / "points.yaml").read_text())
    pts = list(doc["points"])
    for k, (x, y) in enumerate([(x, y) for x in (60, 250, 450, 560) for y in (60, 180, 300)][:13]):
        pts.append({"id": f"P{6 + k}", "role": "blade", "x": float(x), "y": float(y), "size": 32})
    return points_yaml(out, pts, reference_length_mm=doc["reference_length_mm"])


class PublishTimes:
    """A publisher wrapper that notes the wall time at which each raw message with a header was published."""

    def __init__(self, pub, times: dict):
        self._pub, self._times = pub, times

    def publish(self, raw) -> None:
        from bladevib_ros.nodes.bag_player import cdr_stamp_ns

        if isinstance(raw, (bytes, memoryview)) and self._pub.msg_type.__name__ == "CompressedImage":
            self._times.setdefault(cdr_stamp_ns(bytes(raw)), time.monotonic())
        self._pub.publish(raw)

    def __getattr__(self, name):
        return getattr(self._pub, name)


def overload_run(bag: Path, points: Path, rate: float):
    """bag_player at ``rate`` x real time -> undistort -> tracker (20 points), one process.

    Returns (images played, tracker outputs, explicit drops, frames lost on the way to undistort,
    latencies s). The lost ones are undistort's ``missing_frames`` less the recording's own gaps: on a
    loaded machine the transport's sensor-data queue overflows before undistort takes the frames (it
    counts them from the stamp gaps). The latency of a frame is the wall time from the player's
    publication to the tracks message, both seen by a listener node.
    """
    import threading

    from rclpy.node import Node
    from sensor_msgs.msg import PointCloud2

    from bladevib_ros.graph import GraphSpec, InProcessGraph
    from bladevib_ros.nodes.common import SENSOR_QOS
    from bladevib_ros.paths import config_dir

    spec = GraphSpec(config_dir() / "graph.yaml", nodes=("bag_player", "undistort", "tracker"),
                     overrides={"bag_player": {"bag": str(bag), "rate": rate, "telemetry": False, "settle_s": 0.2},
                                "tracker": {"points_file": str(points)}})
    g = InProcessGraph(spec)
    sent, done = {}, {}
    listener = Node("latency_probe", context=g.context)
    stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731
    player = g.nodes["bag_player"]
    player._bag_pubs = {t: PublishTimes(p, sent) for t, p in player._bag_pubs.items()}  # when each image left
    listener.create_subscription(PointCloud2, "tracks", lambda m: done.setdefault(stamp(m), time.monotonic()), SENSOR_QOS)
    g.executor.add_node(listener)
    nodes = g.nodes
    g.run(threading.Event())
    counters = {name: dict(n.diag.counters) for name, n in nodes.items()}
    drops = sum(v for name in ("undistort", "tracker") for k, v in counters[name].items() if "drop" in k)
    latency = [done[s] - sent[s] for s in sorted(done) if s in sent]
    lost = counters["undistort"].get("missing_frames", 0) - recorded_gaps(bag)
    return counters["bag_player"].get("images", 0), counters["tracker"].get("frames_out", 0), drops, lost, latency


def recorded_gaps(bag: Path) -> int:
    """Frames missing from the recording itself, counted by undistort's FrameClock at the recording's period."""
    from bladevib_ros.core.framing import FrameClock
    from bladevib_ros.io.bag import COMPRESSED_TOPIC, stamp_to_ns

    with SessionBag(bag) as b:
        stamps_ns = [stamp_to_ns(b.deserialize(raw, conn.msgtype).header.stamp)
                     for _, _, raw, conn in b.messages([COMPRESSED_TOPIC])]
    clock = FrameClock(period_ns=int(np.median(np.diff(stamps_ns))))
    for stamp_ns in stamps_ns:
        clock.check(stamp_ns)
    return clock.dropped


@pytest.fixture(scope="module")
def overload(tmp_path_factory):
    """One replay at 2x real time with 20 points, shared by the overload tests."""
    from faults import session

    bag = session()
    return overload_run(bag, twenty_points(bag, tmp_path_factory.mktemp("overload") / "p20.yaml"), 2.0)


def test_overload_latency_bounded(overload):
    """2x real time with 20 points: the tracker falls behind, but the latency does not grow (no queue
    builds up: old frames are dropped, not buffered) and the player plays every frame on time. The
    bounds are against the run's own start (which holds the tracker's first frame, its slowest), so
    that a loaded machine slows both alike; a queue would make the latency grow through the run."""
    played, processed, _, _, latency = overload
    assert played == 238 and processed >= 10
    third = max(len(latency) // 3, 1)
    assert np.median(latency[-third:]) <= 1.5 * np.median(latency[:third]) + 0.1
    assert max(latency[-third:]) <= max(latency[:third]) + 0.1


def test_overload_drops_are_counted(overload):
    """Every frame played is processed, counted as dropped, or counted as missing by undistort (lost
    on the way there) on /diagnostics: never silently."""
    played, processed, drops, lost, _ = overload
    assert lost >= 0
    assert processed + drops + lost == played, f"{played - processed - drops - lost} frames lost silently " \
        f"({processed} processed, {drops} counted as dropped, {lost} counted as missing on the way)"


def children_of(pid: int) -> dict[int, str]:
    """Child pids of ``pid`` with their command lines (from /proc; no psutil here)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                out[int(child)] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                pass
    return out


def looping_params(tmp_path: Path) -> Path:
    """config/graph.yaml with the player in real time and looping (a live stream that does not end)."""
    import yaml

    from bladevib_ros.paths import config_dir

    doc = yaml.safe_load((config_dir() / "graph.yaml").read_text())
    doc["/**/bag_player"]["ros__parameters"].update(rate=1.0, loop=True)
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.slow
def test_graph_processes_node_killed(tmp_path):
    """Under `bladevib graph --processes`, SIGKILL the tracker: the graph must keep the other nodes
    running and bring the tracker back (its summary then shows every node alive)."""
    from faults import session

    bag = session()
    graph = subprocess.Popen([sys.executable, "-m", "bladevib_ros.cli", "graph", "--processes", "--bag", str(bag),
                              "--params", str(looping_params(tmp_path)), "--duration", "40"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 30
        tracker = None
        while tracker is None and time.monotonic() < deadline:
            time.sleep(0.5)
            tracker = next((pid for pid, cmd in children_of(graph.pid).items() if "nodes.tracker" in cmd), None)
        assert tracker is not None, "no tracker process"
        time.sleep(8.0)  # running
        os.kill(tracker, signal.SIGKILL)
        time.sleep(5.0)
        assert graph.poll() is None, "the graph stopped when one node died"
        restarted = [pid for pid, cmd in children_of(graph.pid).items() if "nodes.tracker" in cmd and pid != tracker]
        assert restarted, "the tracker was not restarted"
    finally:
        if graph.poll() is None:
            graph.send_signal(signal.SIGINT)
        out, err = graph.communicate(timeout=20)
    assert graph.returncode == 0 and "tracker: alive" in out, out + err
