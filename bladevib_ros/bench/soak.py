"""Soak / overload benchmark: the live graph in one process per node, a looping bag at 2x real time.

``bladevib graph --processes`` with ``bag_player`` (``rate: 2.0``, ``loop: true``) and 20
points on a 640x360 60 fps session. Every ``SAMPLE_S`` each node's VmRSS and RssAnon
are read from ``/proc``; memory is flat when the least-squares slope after warm-up
(MB/min) is near zero. Drops per node from the health line. Own ROS domain unless
``ROS_DOMAIN_ID`` is set.

    python -m bladevib_ros.bench.soak --quick        # 2 minutes, writes docs/bench/soak.md
    python -m bladevib_ros.bench.soak --minutes 30   # the 30-minute soak
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SAMPLE_S = 2.0
WARMUP_S = 20.0  # imports, map builds, first windows of the modal identifier
RATE = 2.0
N_POINTS = 20
NODES = ("bag_player", "undistort", "tracker", "drift_compensator", "modal_identifier")
TIMELINE_ROWS = 6  # RSS rows over the run in the page


def rss_mb(pid: int, key: str = "VmRSS") -> float | None:
    """A memory line of ``/proc/<pid>/status`` in MB: VmRSS (total), RssAnon (heap), RssShmem (DDS segments)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def node_pids(graph_pid: int) -> dict[str, int]:
    """Node name -> pid of the graph's node processes (their command line names the node module)."""
    out = {}
    for task in Path(f"/proc/{graph_pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                cmd = Path(f"/proc/{child}/cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            for name in NODES:
                if f"bladevib_ros.nodes.{name} " in cmd.replace("\0", " "):
                    out[name] = int(child)
    return out


def soak_inputs(workdir: Path) -> tuple[Path, Path, Path]:
    """(session bag, 20-point points.yaml, parameter file with the player at 2x, looping)."""
    import yaml

    from bladevib_ros.paths import config_dir
    from bladevib_ros.sim import ensure_session

    bag = Path(ensure_session("ideal", duration_s=4, width=640, height=360))
    doc = yaml.safe_load((bag / "points.yaml").read_text())
    grid = [(x, y) for x in (60, 250, 450, 560) for y in (60, 180, 300)]
    doc["points"] += [{"id": f"P{6 + k}", "role": "blade", "x": float(x), "y": float(y), "size": 32}
                      for k, (x, y) in enumerate(grid[:N_POINTS - len(doc["points"])])]
    points = workdir / "points20.yaml"
    points.write_text(yaml.safe_dump(doc))
    params = yaml.safe_load((config_dir() / "graph.yaml").read_text())
    params["/**/bag_player"]["ros__parameters"].update(rate=RATE, loop=True)
    params["/**/modal_identifier"]["ros__parameters"].update(window_s=4.0, hop_s=1.0)  # the session is 4 s long
    params_file = workdir / "graph.yaml"
    params_file.write_text(yaml.safe_dump(params))
    return bag, points, params_file


def soak(duration_s: float) -> tuple[dict[str, list[tuple[float, float, float]]], str, float]:
    """Run the graph for ``duration_s``; returns ({node: [(t_s, rss_mb, anon_mb)]}, health line, wall s)."""
    with tempfile.TemporaryDirectory() as tmp:
        bag, points, params = soak_inputs(Path(tmp))
        cmd = [sys.executable, "-m", "bladevib_ros.cli", "graph", "--processes", "--bag", str(bag), "--points",
               str(points), "--params", str(params), "--duration", str(duration_s)]
        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        # A domain of its own: on the shared default domain another graph's telemetry and tracks would
        # reach these nodes. 215..232: the DDS ports stay above Linux's ephemeral range and below
        # Fast DDS's limit (ROS 2 docs, "The ROS_DOMAIN_ID"); the tests use 1..200.
        env.setdefault("ROS_DOMAIN_ID", str(215 + os.getpid() % 18))
        # The node processes inherit the graph's stdout/stderr. A pipe read only at the end fills
        # (64 KB: a few minutes of throttled warnings) and then blocks every node that logs, so
        # the pipeline stopped while bag_player went on: the output goes to a file instead.
        log_path = Path(tmp) / "graph.log"
        t0 = time.monotonic()
        with log_path.open("w") as log:
            graph = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True, env=env)
            series: dict[str, list[tuple[float, float, float]]] = {n: [] for n in NODES}
            try:
                while graph.poll() is None:
                    t = time.monotonic() - t0
                    for name, pid in node_pids(graph.pid).items():
                        mb, anon = rss_mb(pid), rss_mb(pid, "RssAnon")
                        if mb is not None and anon is not None:
                            series[name].append((t, mb, anon))
                    time.sleep(SAMPLE_S)
            finally:
                if graph.poll() is None:
                    graph.send_signal(signal.SIGINT)
                    graph.wait(timeout=30)
        out = log_path.read_text(errors="replace")
        health = next((ln for ln in out.splitlines() if ln.startswith("graph:")), out.strip()[-300:])
        return series, health, time.monotonic() - t0


def slope_mb_per_min(points: list[tuple[float, ...]], column: int = 1) -> float:
    """Least-squares slope after the warm-up of ``column`` (1: RSS, 2: RssAnon) against time (column 0)."""
    pts = np.array([p for p in points if p[0] >= WARMUP_S])
    if len(pts) < 3:
        return float("nan")
    return float(np.polyfit(pts[:, 0] / 60.0, pts[:, column], 1)[0])


def timeline(series: dict[str, list[tuple[float, float, float]]], duration_s: float) -> str:
    """RSS of every node at the end of the warm-up and at ``TIMELINE_ROWS - 1`` even steps after it."""
    rows = ["| t (min) | " + " | ".join(NODES) + " |", "|---" * (len(NODES) + 1) + "|"]
    for k in range(TIMELINE_ROWS):
        t = WARMUP_S + k * (duration_s - WARMUP_S) / (TIMELINE_ROWS - 1)
        cells = []
        for name in NODES:
            near = min(series[name], key=lambda p: abs(p[0] - t), default=None)
            cells.append(f"{near[1]:.1f}" if near is not None else "-")
        rows.append(f"| {t / 60:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def run(quick: bool, minutes: float | None = None) -> str:
    duration_s = 60.0 * (minutes if minutes is not None else 2.0 if quick else 30.0)
    series, health, wall_s = soak(duration_s)
    rows = ["| node | RSS after warm-up (MB) | RSS at end (MB) | slope after warm-up (MB/min) | "
            "heap (RssAnon) slope (MB/min) | messages | drops |", "|---|---|---|---|---|---|---|"]
    counts = dict(re.findall(r"(\w+): (?:alive|exited \S+|dead), (\d+ msgs, \d+ drops)", health))
    for name in NODES:
        pts = series[name]
        after = [p[1] for p in pts if p[0] >= WARMUP_S]
        msgs, drops = (counts.get(name, "? msgs, ? drops").replace(" msgs", "").replace(" drops", "").split(", "))
        rows.append(f"| {name} | {after[0]:.1f} | {after[-1]:.1f} | {slope_mb_per_min(pts):+.2f} | "
                    f"{slope_mb_per_min(pts, 2):+.2f} | {msgs} | {drops} |"
                    if after else f"| {name} | - | - | - | - | {msgs} | {drops} |")
    return (f"## Soak: {duration_s / 60:.0f} min, `--processes`, {RATE:g}x real time, {N_POINTS} points\n\n"
            f"Session `ideal` 640x360 at 60 fps looping (120 frames/s offered), RSS sampled every "
            f"{SAMPLE_S:g} s, slope fitted after {WARMUP_S:g} s. Wall time {wall_s:.0f} s.\n\n"
            + "\n".join(rows) + "\n\nRSS (MB) over the run:\n\n" + timeline(series, duration_s)
            + f"\n\nGraph health line: `{health}`\n\n"
            "`drops` are the frames each node counted as dropped on /diagnostics: frames offered "
            "beyond what the tracker can take are counted there (`dropped_behind`, docs/reliability.md, "
            "overload row).\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 minutes instead of 30")
    ap.add_argument("--minutes", type=float, help="soak duration (default 30, or 2 with --quick)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[2] / "docs" / "bench" / "soak.md")
    args = ap.parse_args(argv)
    from bladevib_ros.bench.machine import page

    cmd = "python -m bladevib_ros.bench.soak" + (" --quick" if args.quick else "") + \
        (f" --minutes {args.minutes:g}" if args.minutes is not None else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page("Soak and overload benchmark", cmd, run(args.quick, args.minutes)))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
