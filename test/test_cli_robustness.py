"""The CLI as a user meets it: in a terminal (a pseudo-terminal via ``script``) and through a pipe.

Every bad input of every command ends in one line ``bladevib <cmd>: error: ...``,
a non-zero exit and no traceback; ``| head`` ends quietly; ``--help`` and
``--version`` answer without loading the heavy libraries.
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from faults import copy_bag, record_all_bag, storage_files, tiny_bag, truncate_file

BLADEVIB = [sys.executable, "-m", "bladevib_ros.cli"]
needs_script = pytest.mark.skipif(shutil.which("script") is None, reason="util-linux `script` not installed")


def in_terminal(args: list[str], timeout_s: float = 120) -> tuple[int, str]:
    """Run bladevib under a pseudo-terminal (stdin, stdout and stderr a tty): (exit code, what it showed)."""
    cmd = " ".join(shlex.quote(a) for a in BLADEVIB + [str(a) for a in args])
    r = subprocess.run(["script", "-qec", cmd, "/dev/null"], capture_output=True, text=True, timeout=timeout_s,
                       stdin=subprocess.DEVNULL, env=dict(os.environ))
    return r.returncode, r.stdout.replace("\r\n", "\n")


def through_pipe(args: list[str], timeout_s: float = 120) -> tuple[int, str]:
    """Run bladevib with stdout and stderr pipes: (exit code, stderr)."""
    r = subprocess.run(BLADEVIB + [str(a) for a in args], capture_output=True, text=True, timeout=timeout_s,
                       stdin=subprocess.DEVNULL, env=dict(os.environ))
    return r.returncode, r.stderr


def one_line_error(code: int, text: str, command: str | None, words: tuple[str, ...]) -> str | None:
    """None if ``text`` is one error line of ``command`` with ``words`` and ``code`` is non-zero, else what is wrong."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    prefix = f"bladevib {command}: error: " if command else "bladevib: error: "
    if code == 0:
        return f"exit code 0, output {text!r}"
    if "Traceback" in text or len(lines) != 1:
        return f"expected one line, got {text!r}"
    if not lines[0].startswith(prefix):
        return f"not a {prefix!r} line: {lines[0]!r}"
    missing = [w for w in words if w not in lines[0]]
    return f"{missing} not in {lines[0]!r}" if missing else None


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """Broken and awkward inputs, each with one known defect."""
    root = tmp_path_factory.mktemp("bad")
    good = tiny_bag(root / "good", n_frames=10)
    truncated = copy_bag(good, root / "truncated")
    truncate_file(storage_files(truncated)[0], 0.6)
    (root / "notabag").mkdir()
    (root / "garbage_meta").mkdir()
    (root / "garbage_meta" / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    (root / "bad_points.yaml").write_text("points: [{id: P1, x: 1\n")
    (root / "no_t.csv").write_text("time,a\n0,1\n")
    (root / "empty.csv").write_text("")
    (root / "text_cells.csv").write_text("t,a\n0,1\n0.1,abc\n")
    (root / "not_a_video.mp4").write_text("this is not a video\n")
    (root / "empty_dir").mkdir()
    (root / "a_file").write_text("x\n")
    (root / "exists").mkdir()
    return {"root": root, "good": good, "truncated": truncated, "twocam": record_all_bag(root / "twocam", ("/front", "/down"), 5),
            "yuv": _bag_with_encoding(root / "yuv", good, "yuv422"), **{p.stem: p for p in root.iterdir()}}


def _bag_with_encoding(path: Path, src: Path, encoding: str) -> Path:
    """Three sensor_msgs/Image frames in an encoding nobody decodes, with the session's camera_info."""
    from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, TYPESTORE, SessionBag, open_writer

    with SessionBag(src) as bag:
        info = next(raw for _, _, raw, _ in bag.messages([CAMERA_INFO_TOPIC]))
    Image, Header, Time = (TYPESTORE.types[t] for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                                         "builtin_interfaces/msg/Time"))
    writer = open_writer(path)
    ci = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
    im = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=TYPESTORE)
    for i in range(3):
        t_ns = 1_700_000_000_000_000_000 + i * 33_000_000
        msg = Image(header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="camera"),
                    height=360, width=640, encoding=encoding, is_bigendian=0, step=1280,
                    data=np.zeros(360 * 1280, np.uint8))
        writer.write(ci, t_ns, info)
        writer.write(im, t_ns, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    writer.close()
    shutil.copy(src / "points.yaml", path / "points.yaml")
    return path


# (arguments with {name} for a path of ``inputs``, command named in the error line, words the line must hold)
CASES = [
    (["nosuch"], None, ("nosuch",)),
    (["--nosuch-flag"], None, ("--nosuch-flag",)),
    (["analyze"], "analyze", ("bag",)),
    (["analyze", "/nonexistent/bag"], "analyze", ("/nonexistent/bag", "not found")),
    (["analyze", "{notabag}"], "analyze", ("metadata.yaml",)),
    (["analyze", "{garbage_meta}"], "analyze", ("garbage_meta",)),
    (["analyze", "{truncated}", "--out", "{root}/o1"], "analyze", ("truncated", "mcap recover")),
    (["analyze", "{good}", "--points", "/nonexistent/points.yaml"], "analyze", ("/nonexistent/points.yaml",)),
    (["analyze", "{good}", "--points", "{bad_points}"], "analyze", ("bad_points.yaml",)),
    (["analyze", "{good}", "--params", "/nonexistent/graph.yaml"], "analyze", ("/nonexistent/graph.yaml",)),
    (["analyze", "{good}", "--baseline", "{no_t}"], "analyze", ("no_t.csv",)),
    (["analyze", "{twocam}", "--out", "{root}/o2"], "analyze", ("/front/image_raw/compressed", "/down/image_raw/compressed")),
    (["analyze", "{good}", "--image-topic", "/nope/image_raw", "--out", "{root}/o3"], "analyze", ("/nope/image_raw",)),
    (["analyze", "{yuv}", "--out", "{root}/o4"], "analyze", ("yuv422",)),
    (["analyze", "{good}", "--out", "{a_file}"], "analyze", ("a_file",)),
    (["analyze", "{good}", "--nosuch"], "analyze", ("--nosuch",)),
    (["track", "/nonexistent/bag"], "track", ("/nonexistent/bag",)),
    (["track", "{empty_dir}", "--fps", "30"], "track", ("empty_dir",)),
    (["track", "{good}", "--points", "{bad_points}"], "track", ("bad_points.yaml",)),
    (["track", "{truncated}", "--out", "{root}/t.csv"], "track", ("truncated",)),
    (["modal", "/nonexistent/signals.csv"], "modal", ("/nonexistent/signals.csv",)),
    (["modal", "{no_t}"], "modal", ("no_t.csv",)),
    (["modal", "{empty}"], "modal", ("empty.csv",)),
    (["modal", "{text_cells}"], "modal", ("abc",)),
    (["simulate", "nosuchscene", "{root}/sim1"], "simulate", ("nosuchscene",)),
    (["simulate", "ideal", "{exists}"], "simulate", ("exists",)),
    (["calibrate", "/nonexistent/images", "--board", "9x6", "--square-mm", "25"], "calibrate", ("/nonexistent/images",)),
    (["calibrate", "{empty_dir}", "--board", "9x6", "--square-mm", "25"], "calibrate", ("empty_dir",)),
    (["calibrate", "{not_a_video}", "--board", "9x6", "--square-mm", "25"], "calibrate", ("not_a_video.mp4",)),
    (["calibrate", "{good}", "--board", "9by6", "--square-mm", "25"], "calibrate", ("9by6",)),
    (["calibrate", "{good}", "--board", "9x6"], "calibrate", ("--square-mm",)),
    (["graph", "--params", "/nonexistent/graph.yaml"], "graph", ("/nonexistent/graph.yaml",)),
    (["graph", "--nodes", "nosuchnode"], "graph", ("nosuchnode",)),
    (["demo", "--bag", "/nonexistent/bag"], "demo", ("/nonexistent/bag",)),
    (["bench", "--only", "nosuch"], "bench", ("nosuch",)),
]


def _expand(args: list[str], inputs: dict[str, Path]) -> list[str]:
    return [a.format(**inputs) for a in args]


# the quick run (every commit) takes one case per kind of fault; the slow run takes them all
QUICK = [0, 3, 6, 11, 13, 17, 22, 26, 29, 34]


def _all_cases(run, inputs, cases) -> list[str]:
    """Run ``cases`` (two at a time: the machine's two cores), return the failures."""
    def one(case):
        args, command, words = case
        code, text = run(_expand(args, inputs))
        problem = one_line_error(code, text, command, words)
        return f"bladevib {' '.join(args)}: {problem}" if problem else None

    with ThreadPoolExecutor(2) as pool:
        return [p for p in pool.map(one, cases) if p]


def test_enough_cases_over_every_command():
    from bladevib_ros.cli import COMMANDS

    assert len(CASES) >= 30
    # every command of ours (others' commands have their own bad-input tests)
    assert {"analyze", "track", "modal", "simulate", "calibrate", "graph", "demo", "bench"} <= {c for _, c, _ in CASES}
    assert set(COMMANDS) >= {c for _, c, _ in CASES if c}


@needs_script
@pytest.mark.parametrize("cases", [pytest.param(QUICK, id="quick"), pytest.param(range(len(CASES)), id="all",
                                                                                   marks=pytest.mark.slow)])
def test_bad_input_in_a_terminal_is_one_line(inputs, cases):
    failures = _all_cases(in_terminal, inputs, [CASES[i] for i in cases])
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("cases", [pytest.param(QUICK, id="quick"), pytest.param(range(len(CASES)), id="all",
                                                                                   marks=pytest.mark.slow)])
def test_bad_input_through_a_pipe_is_one_line(inputs, cases):
    failures = _all_cases(through_pipe, inputs, [CASES[i] for i in cases])
    assert not failures, "\n".join(failures)


def test_debug_shows_the_traceback(inputs):
    code, err = through_pipe(["analyze", "/nonexistent/bag", "--debug"])
    assert code == 2 and "Traceback" in err and err.rstrip().splitlines()[-1].startswith("bladevib analyze: error:")


@needs_script
def test_analyze_in_a_terminal_shows_progress_and_succeeds(tmp_path):
    """The progress bar path (stderr a terminal) runs to the end and writes every output."""
    bag = record_all_bag(tmp_path / "bag", n_frames=40)
    code, shown = in_terminal(["analyze", bag, "--out", tmp_path / "out"])
    assert code == 0, shown
    assert "Traceback" not in shown and "analyze: wrote" in shown
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"displacement.csv", "modal.json", "report.html", "run.json"}


def test_analyze_removes_the_stale_outputs_of_an_earlier_run(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=30)
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text('{"displacement": []}')  # of an earlier synthetic session
    (out / "notes.txt").write_text("mine")
    code, err = through_pipe(["analyze", bag, "--out", out])
    assert code == 0, err
    assert not (out / "metrics.json").exists() and (out / "notes.txt").read_text() == "mine"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
    assert json.loads((out / "run.json").read_text())["frames"]["used"] == 30


def test_broken_pipe_is_a_quiet_exit():
    """``bladevib ... | head -1``: the reader leaves after one line; no BrokenPipe traceback."""
    code = ("import sys; from bladevib_ros.cli import main; import bladevib_ros.commands.modal as m;"
            "m.run = lambda args: [print('line', i) for i in range(100000)] and 0; sys.exit(main(['modal', 'x.csv']))")
    r = subprocess.run(f"{shlex.quote(sys.executable)} -c {shlex.quote(code)} | head -1", shell=True,  # noqa: S602 - fixed text
                       capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert r.stdout == "line 0\n"
    assert r.stderr == "", r.stderr


def test_help_and_version_do_not_load_the_heavy_libraries():
    """``bladevib --help`` / ``--version`` answer without numpy, scipy, cv2 or rclpy, well inside 1 s."""
    probe = ("import sys, contextlib, io; from bladevib_ros.cli import main\n"
             "for argv in (['--help'], ['--version']):\n"
             "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit): main(argv)\n"
             "print(','.join(m for m in ('numpy', 'scipy', 'cv2', 'rclpy', 'matplotlib') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""
    t0 = time.perf_counter()
    r = subprocess.run(BLADEVIB + ["--version"], capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert time.perf_counter() - t0 < 1.0
    from bladevib_ros import __version__
    assert r.returncode == 0 and r.stdout.strip() == f"bladevib {__version__}"


def test_ctrl_c_ends_analyze_quietly(tmp_path):
    """Ctrl-C reaches the whole process group (analyze and its frame decoder): exit 130, no traceback."""
    import signal

    from faults import session

    # the 9 s session: the 4 s one is analysed in under 3 s on a quiet machine, before the Ctrl-C
    proc = subprocess.Popen(BLADEVIB + ["analyze", str(session(long=True)), "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=dict(os.environ))
    time.sleep(3.0)  # imports done, frames being decoded and tracked
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err, err
