"""The live console: its extra CPU, click → first displacement, and the replay of the points it added.

On the simulated ``ideal`` session (720p, 60 fps, 7 points), as subprocesses:
CPU per displacement of ``bladevib console`` against ``bladevib graph`` in lockstep
(ratio of medians); latency (s) from a click (``POST /api/points``) to the first
``/events`` value of the new point; replay of a ``--record``-ed run through the
console and through ``bladevib analyze`` (the recorded changes applied), ``displacement`` compared stamp by stamp.

    python -m bladevib_ros.bench.console [--quick]   # writes docs/bench/console.md
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import yaml

from bladevib_ros.bench.graph import Probe, cpu_s, load_line, params_file, ros_env
from bladevib_ros.bench.machine import fmt

SCENE = "ideal"
DURATION_S = 10.0
CAMERA_PREFIXES = ("/camera/image_raw", "/camera/camera_info")  # telemetry: the session's tlog
SAMPLE_S = 0.25


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "bladevib_ros.cli", *args]


class EventClient:
    """Reads the console's ``/events`` like the page: fetches each new frame, notes when each point first has a value."""

    def __init__(self, url: str):
        self.url = url
        self.first_value_s: dict[str, float] = {}
        self.events = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        frame_seq = 0
        with urllib.request.urlopen(self.url + "events", timeout=60) as stream:
            for line in stream:
                if self._stop.is_set():
                    return
                if not line.startswith(b"data: "):
                    continue
                now = time.monotonic()
                update = json.loads(line[6:])
                self.events += 1
                for k, pid in enumerate(update["trace_ids"]):
                    if pid not in self.first_value_s and any(row[k + 1] is not None for row in update["samples"]):
                        self.first_value_s[pid] = now
                if update["frame_seq"] != frame_seq:
                    frame_seq = update["frame_seq"]
                    urllib.request.urlopen(self.url + "frame.jpg", timeout=10).read()

    def close(self) -> None:
        self._stop.set()


def click(url: str, x: float, y: float, point_id: str | None = None) -> str:
    """Add a point at (x, y) px, or move ``point_id`` there; the id added or moved."""
    body = {"x": x, "y": y} if point_id is None else {"id": point_id, "x": x, "y": y}
    req = urllib.request.Request(url + "api/points", data=json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return next(iter(json.loads(resp.read()).values()))


def state(url: str) -> dict:
    with urllib.request.urlopen(url + "api/state", timeout=10) as resp:
        return json.loads(resp.read())


def _address(out_path: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        for line in out_path.read_text().splitlines():
            if line.startswith("console: http://"):
                return line.split(" ", 1)[1]
        time.sleep(0.1)
    raise RuntimeError(f"no console address line: {out_path.read_text()[-500:]}")


def cpu_per_frame_ms(cmd: list[str], probe: Probe, console: bool, workdir: Path) -> tuple[float, float]:
    """(CPU ms of the graph process per displacement, displacements per second) over the playback window."""
    probe.reset()
    out_path = workdir / "out.txt"
    samples = []
    with out_path.open("w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))
        client = EventClient(_address(out_path, proc)) if console else None
        while proc.poll() is None:
            if (c := cpu_s(proc.pid)) is not None:
                samples.append((time.monotonic_ns(), c))
            time.sleep(SAMPLE_S)
        if client is not None:
            client.close()
    stamps = sorted(set(probe.image_ns) & set(probe.displacement_ns))
    t0, t1 = probe.image_ns[stamps[0]], probe.displacement_ns[stamps[-1]]
    inside = [s for s in samples if t0 <= s[0] <= t1]
    frames = sum(t0 <= probe.displacement_ns[s] <= t1 for s in stamps)
    if len(inside) < 2 or not frames:  # the probe saw (almost) nothing: no figure rather than a wrong one
        return float("nan"), float("nan")
    cpu_ms = 1e3 * (inside[-1][1] - inside[0][1]) / frames * (t1 - t0) / (inside[-1][0] - inside[0][0])
    return cpu_ms, frames / ((t1 - t0) * 1e-9)


def per_second_ms(bag: Path) -> float:
    """CPU ms per second of the console's work that follows the clock, not the frames (same process as the runs):
    5 overlays (draw + JPEG of a 720p frame), 10 ``/events`` updates (state with 20 s of 60 fps traces of
    the 7 points' blade points, JSON) and one spectrum."""
    from bladevib_ros.core.types import DisplacementFrame, TrackFrame
    from bladevib_ros.io.points import load_points
    from bladevib_ros.report.overlay import draw_overlay, encode_jpeg
    from bladevib_ros.web.console_state import ConsoleState

    points = load_points(bag / "points.yaml")
    ids = [p.id for p in points.blade]
    n = len(points.points)
    tracks = TrackFrame(0, np.array([p.x for p in points.points]), np.array([p.y for p in points.points]), np.ones(n),
                        np.full(n, 0.9), np.ones(n, bool))
    image = (np.random.default_rng(0).random((720, 1280)) * 255).astype(np.uint8)  # noise: the dearest JPEG
    st = ConsoleState(points)
    for k in range(1200):
        st.add_displacement(DisplacementFrame(k * 16_666_667, ids, np.sin(np.arange(len(ids)) + k / 10), np.zeros(len(ids)),
                                              np.ones(len(ids), bool)))
    cursor = st.update(0)["cursor"] - 6  # an update: the 6 samples of 0.1 s at 60 fps
    t0 = time.process_time()
    for _ in range(10):
        for _ in range(5):
            encode_jpeg(draw_overlay(image, points, tracks, 9.0), 80)
        seq = -1
        for _ in range(10):  # the spectrum is computed and sent in the first and then once a second
            update = st.update(cursor, seq)
            json.dumps(update)
            seq = update["spectrum_seq"]
        st._spectrum_at = None  # a new second: the spectrum again
    return 1e3 * (time.process_time() - t0) / 10


def midpoints(url: str) -> list[tuple[float, float]]:
    """Where to click: halfway between consecutive blade points as they are tracked now (on the blade's edge)."""
    now = state(url)
    blade = [xy for p, xy in zip(now["points"], now["tracked"]) if p["role"] == "blade" and xy is not None]
    return [((a[0] + b[0]) / 2, (a[1] + b[1]) / 2) for a, b in zip(blade, blade[1:])]


def click_latencies(bag: Path, params: Path, workdir: Path, n_clicks: int) -> tuple[list[float], list[float]]:
    """(page latencies, node latencies) [s] of ``n_clicks`` clicks 2 s apart, console at real time."""
    out_path = workdir / "latency.txt"
    with out_path.open("w") as out:
        proc = subprocess.Popen(_cli("console", str(bag), "--params", str(params), "--rate", "1",
                                     "--duration", "120"), stdout=out, stderr=subprocess.STDOUT)
        try:
            url = _address(out_path, proc)
            client = EventClient(url)
            while not state(url)["samples"]:
                time.sleep(0.2)
            time.sleep(1.0)
            page = []
            for k in range(n_clicks):
                x, y = midpoints(url)[k % 4]  # P1-P2, P2-P3, ...: the clicked points stay apart
                t_post = time.monotonic()
                pid = click(url, x, y)
                while pid not in client.first_value_s and time.monotonic() < t_post + 5 and proc.poll() is None:
                    time.sleep(0.01)
                page.append(client.first_value_s.get(pid, float("nan")) - t_post)
                time.sleep(max(0.0, t_post + 2.0 - time.monotonic()))
            node = [c["latency_s"] if c["latency_s"] is not None else float("nan") for c in state(url)["clicks"]]
            client.close()
        finally:
            proc.terminate()
            proc.wait(30)
    return page, node


def session_inputs(recorded: Path, out: Path, session: Path) -> Path:
    """A bag of the recorded session's camera topics and its points changes as the tracker took them
    (:func:`~bladevib_ros.io.points.recorded_changes`), with the session's points.yaml and telemetry.tlog: the
    inputs of the live run, replayable like the original. The changes go on ``/bladevib/points`` right after
    the first camera message, so a replay's tracker has them before the image each is stamped for."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String

    from bladevib_ros.io.bag import TYPESTORE, open_writer
    from bladevib_ros.io.points import POINTS_TOPIC, change_text, recorded_changes

    changes = recorded_changes(recorded)
    writer = open_writer(out)
    try:
        with AnyReader([recorded], default_typestore=TYPESTORE) as reader:
            keep = [c for c in reader.connections if c.topic.startswith(CAMERA_PREFIXES)]
            conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TYPESTORE) for c in keep}
            points = writer.add_connection(POINTS_TOPIC, "std_msgs/msg/String", typestore=TYPESTORE) if changes else None
            for k, (conn, t_ns, raw) in enumerate(reader.messages(connections=keep)):
                writer.write(conns[conn.id], t_ns, raw)
                for change in changes if k == 0 else ():
                    text = change_text(change.points, change.from_stamp_ns, change.moved)
                    writer.write(points, t_ns, TYPESTORE.serialize_cdr(String(data=text), "std_msgs/msg/String"))
    finally:
        writer.close()
    for name in ("points.yaml", "telemetry.tlog"):
        if (session / name).is_file():
            shutil.copy(session / name, out / name)
    return out


def records(bag: Path, topic: str) -> dict[int, np.ndarray]:
    """stamp ns -> the point records of ``topic`` (``/displacement`` or ``/tracks``) in a recorded bag."""
    from rosbags.highlevel import AnyReader

    from bladevib_ros.io.bag import TYPESTORE
    from bladevib_ros.nodes.messages import DISPLACEMENT_DTYPE, TRACK_DTYPE

    dtype = TRACK_DTYPE if topic == "/tracks" else DISPLACEMENT_DTYPE
    out = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = np.frombuffer(
                msg.data.tobytes(), dtype).copy()
    return out


def max_track_diff_px(live: dict[int, np.ndarray], replay: dict[int, np.ndarray]) -> float:
    """Largest |x|, |y| difference [px] of the tracks at common stamps with the same points (NaN: none)."""
    diffs = [np.nanmax(np.abs(np.concatenate([live[s][k] - replay[s][k] for k in ("x", "y")])), initial=0.0)
             for s in set(live) & set(replay) if len(live[s]) == len(replay[s])]
    return float(max(diffs)) if diffs else float("nan")


def compare(live: dict[int, np.ndarray], replay: dict[int, np.ndarray]) -> dict:
    """Common stamps, those with the same points and validity, the largest |difference| [mm] where valid."""
    common = sorted(set(live) & set(replay))
    same_layout = [s for s in common if np.array_equal(live[s]["id"], replay[s]["id"])
                   and np.array_equal(live[s]["valid"], replay[s]["valid"])]
    diff = max((float(np.max(np.abs(np.concatenate([live[s][k][live[s]["valid"] > 0] - replay[s][k][replay[s]["valid"] > 0]
                                                    for k in ("dx_mm", "dy_mm")])), initial=0.0)) for s in same_layout),
               default=float("nan"))
    widest = max((len(live[s]) for s in common), default=0)
    differing = [i for i, s in enumerate(common) if s in same_layout and not all(
        np.array_equal(live[s][k], replay[s][k]) for k in ("dx_mm", "dy_mm"))]
    return {"live": len(live), "replay": len(replay), "common": len(common), "same_layout": len(same_layout),
            "max_diff_mm": diff, "with_new_point": sum(len(live[s]) == widest for s in common), "points": widest,
            "first_differing": differing[0] if differing else None,
            "switch": next((i for i, s in enumerate(common) if len(live[s]) == widest), None)}


def replay_check(bag: Path, params: Path, workdir: Path) -> dict:
    rec1, rec2 = workdir / "live", workdir / "replay"
    out_path = workdir / "live.txt"
    with out_path.open("w") as out:
        proc = subprocess.Popen(_cli("console", str(bag), "--params", str(params), "--rate", "0", "--record", str(rec1),
                                     "--duration", "400"), stdout=out, stderr=subprocess.STDOUT)
        url = _address(out_path, proc)
        while len(state(url)["samples"]) < 60:
            time.sleep(0.2)
        x, y = midpoints(url)[0]
        click(url, x, y)  # P6 between P1 and P2
        n = len(state(url)["samples"])
        while len(state(url)["samples"]) < n + 60 and proc.poll() is None:
            time.sleep(0.2)
        x, y = midpoints(url)[2]
        click(url, x, y, "P2")  # P2 moved between P3 and P4
        proc.wait(600)
    inputs = session_inputs(rec1, workdir / "inputs", bag)
    with (workdir / "replay.txt").open("w") as out:
        subprocess.run(_cli("console", str(inputs), "--params", str(params), "--rate", "0", "--record", str(rec2),
                            "--duration", "400"), stdout=out, stderr=subprocess.STDOUT, timeout=600)
    live = records(rec1, "/displacement")
    result = compare(live, records(rec2, "/displacement"))
    result["max_track_diff_px"] = max_track_diff_px(records(rec1, "/tracks"), records(rec2, "/tracks"))
    result["analyze"] = compare_analyze(live, inputs, params)
    return result


def compare_analyze(live: dict[int, np.ndarray], inputs: Path, params: Path) -> dict:
    """``bladevib analyze``'s pass (the recorded changes applied) against the live displacement, stamp by stamp."""
    from bladevib_ros.io.points import recorded_changes
    from bladevib_ros.pipeline import PipelineParams
    from bladevib_ros.points_replay import analyze_with_changes

    res = analyze_with_changes(inputs, params=PipelineParams.from_file(params), decoder=None)
    ids = res.points.ids
    offline = {d.stamp_ns: d for d in res.displacement}
    common = sorted(set(live) & set(offline))
    diffs, valid_differs = [], 0
    for s in common:
        d = offline[s]
        column = {pid: j for j, pid in enumerate(d.ids)}
        for rec in live[s]:
            j = column[ids[rec["id"]]]
            if bool(rec["valid"]) != bool(d.valid[j]):
                valid_differs += 1
            elif rec["valid"]:
                diffs.append(max(abs(rec["dx_mm"] - d.dx_mm[j]), abs(rec["dy_mm"] - d.dy_mm[j])))
    return {"live": len(live), "offline": len(offline), "common": len(common), "valid_differs": valid_differs,
            "values": len(diffs), "max_diff_mm": max(diffs, default=float("nan")),
            "changes": len(recorded_changes(inputs))}


def _spread_pct(runs: list[tuple[float, float]]) -> float:
    """(max - min) / median of a case's ms/frame, in % (NaN with one run)."""
    ms = [m for m, _ in runs if np.isfinite(m)]
    return 100 * (max(ms) - min(ms)) / float(np.median(ms)) if len(ms) > 1 else float("nan")


def report(graph: list[tuple[float, float]], console: list[tuple[float, float]], clock_ms: float, page: list[float],
           node: list[float], replay: dict, load_before: str, load_after: str) -> str:
    g, c = (float(np.nanmedian([ms for ms, _ in runs])) for runs in (graph, console))
    fps = float(np.nanmedian([f for _, f in console]))
    per_frame = c - g - clock_ms / fps  # what follows the frames, the clock's share taken out
    extra_60 = (per_frame * 60 + clock_ms) / (g * 60)
    a = replay["analyze"]
    return (
        "## Live console (`bench/console.py`)\n\n"
        f"Session `{SCENE}`, {DURATION_S:g} s, 1280x720 at 60 fps, 7 points; {load_before} before, {load_after} after "
        "(2 shared cores: compare the ratios, not the absolute times).\n\n"
        "**CPU** (lockstep, nothing dropped; CPU time of the graph process over the playback window per displacement, "
        "runs alternated):\n\n"
        "| case | runs [ms/frame] | frames/s | median [ms/frame] |\n|---|---|---|---|\n"
        f"| `bladevib graph` | {', '.join(fmt(v, 1) for v, _ in graph)} | {', '.join(fmt(f, 1) for _, f in graph)} "
        f"| {fmt(g, 1)} |\n"
        f"| `bladevib console` (+ the console node, an `/events` client fetching every frame) | "
        f"{', '.join(fmt(v, 1) for v, _ in console)} | {', '.join(fmt(f, 1) for _, f in console)} | {fmt(c, 1)} |\n\n"
        f"In lockstep here the graph runs at {fps:.1f} frames/s, so the console's work that follows the clock "
        f"(5 overlays, 10 `/events` updates and one spectrum a second: {clock_ms:.1f} ms of CPU per second, timed in the bench "
        f"process) is charged to {fps:.1f} frames instead of 60: extra per frame measured {c - g:+.1f} ms = "
        f"{per_frame:.2f} ms per frame + {clock_ms:.1f} ms/s ÷ {fps:.1f} frames/s. At 60 fps that is "
        f"({per_frame:.2f} × 60 + {clock_ms:.1f}) ms/s against the graph's {g:.1f} × 60 ms/s: "
        f"**{100 * extra_60:+.1f} % extra CPU** (target ≤ 10 %; lockstep as measured: {100 * (c / g - 1):+.1f} %). "
        f"Run to run the graph alone varies by {_spread_pct(graph):.0f} % here (the other users' load changes "
        "between runs): a difference below that is noise.\n\n"
        "**Click → first displacement** (console at real time, clicks 2 s apart):\n\n"
        "| | each click [s] | median [s] |\n|---|---|---|\n"
        f"| on the page (`/events` update carrying the new point) | {', '.join(fmt(v, 2) for v in page)} | "
        f"{fmt(float(np.nanmedian(page)), 2)} |\n"
        f"| at the console node (displacement message) | {', '.join(fmt(v, 2) for v in node)} | "
        f"{fmt(float(np.nanmedian(node)), 2)} |\n\n"
        "Target ≤ 0.5 s. A click applies from the newest tracked frame + `lead_s` (0.1 s of stamp time, so that "
        "the frames already on their way keep the old points and a replay switches at the same frame); the console "
        "takes the tapped topics and the page gets updates every 0.1 s.\n\n"
        "**Replay of the recorded points** (console in lockstep with `--record`; a point added, then one moved; the recorded camera "
        "topics and the changes as the tracker took them (`/bladevib/points_applied`) with the session's "
        "`telemetry.tlog` replayed through the console again): "
        f"{replay['common']} of {replay['live']} live / {replay['replay']} replayed `displacement` stamps in common, "
        f"{replay['same_layout']} with the same points and validity, {replay['with_new_point']} with the added point "
        f"({replay['points']} blade points); largest difference **{replay['max_diff_mm']:.3g} mm** (target ≤ 1e-6 mm); "
        f"tracks: largest difference {replay['max_track_diff_px']:.3g} px; the added point from frame {replay['switch']} on, "
        f"first frame whose displacement differs: {replay['first_differing']}.\n\n"
        f"**`bladevib analyze` of the same inputs** (`points_replay.analyze_with_changes`: the recorded changes applied "
        f"at the images the tracker took them at, each stretch drift-compensated on its own; {a['changes']} changes): {a['common']} of {a['live']} live / "
        f"{a['offline']} offline displacement stamps in common, {a['values']} values compared, validity differs in "
        f"{a['valid_differs']}; largest difference **{a['max_diff_mm']:.3g} mm** (target ≤ 1e-6 mm).\n"
    )


def run(quick: bool = False) -> str:
    from bladevib_ros.sim import ensure_session

    ros_env()
    bag = Path(ensure_session(SCENE, duration_s=DURATION_S))
    load_before = load_line()
    repeats = 1 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lockstep = params_file(work, 0.0, DURATION_S)  # waits for the probe (min_subscribers: 2)
        probe = Probe(bag)
        graph, console = [], []
        try:
            for _ in range(repeats):
                graph.append(cpu_per_frame_ms(_cli("graph", "--bag", str(bag), "--params", str(lockstep)), probe,
                                              False, work))
                console.append(cpu_per_frame_ms(_cli("console", str(bag), "--params", str(lockstep), "--rate", "0"),
                                                probe, True, work))
        finally:
            probe.close()
        clock_ms = per_second_ms(bag)
        plain = params_file(work, 1.0, DURATION_S)
        doc = yaml.safe_load(plain.read_text())
        doc["/**/bag_player"]["ros__parameters"].pop("min_subscribers")  # no probe from here on
        plain.write_text(yaml.safe_dump(doc))
        page, node = click_latencies(bag, plain, work, 2 if quick else 4)
        replay = replay_check(bag, plain, work)
    return report(graph, console, clock_ms, page, node, replay, load_before, load_line())


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("console", "Live console benchmark", run, argv)


if __name__ == "__main__":
    sys.exit(main())
