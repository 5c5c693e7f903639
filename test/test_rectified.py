"""Frames decoded by the worker process are the caller's own, and its faults reach the caller."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from faults import copy_bag, session, storage_files, tiny_bag, truncate_file
from session_bags import write_session

from bladevib_ros.io.bag import BagError, FrameStats, SessionBag
from bladevib_ros.io.rectified import AHEAD_FRAMES, READER_THREAD, bag_frames, worker_frames


def _in_process(bag: Path, rectify: bool = True) -> tuple[list[tuple[int, np.ndarray]], FrameStats]:
    with SessionBag(bag) as s:
        return list(bag_frames(s, rectify, mono16=True)), s.frame_stats  # what the worker hands on


def _decoder_children() -> list[int]:
    """Pids of this process's children that run the frame decoder."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd = (entry / "cmdline").read_bytes()
            except (OSError, IndexError):
                continue
            if ppid == os.getpid() and b"bladevib_ros.io.rectified" in cmd:
                pids.append(int(entry.name))
    return pids


@pytest.mark.parametrize("rectify", [True, False])
def test_worker_frames_are_the_same_arrays_as_in_process(tmp_path, rectify):
    bag = tiny_bag(tmp_path / "bag", n_frames=12)
    expected, expected_stats = _in_process(bag, rectify)
    stats = FrameStats()
    got = list(worker_frames(bag, stats, rectify))
    assert [t for t, _ in got] == [t for t, _ in expected]
    for (_, a), (_, b) in zip(got, expected):
        assert a.dtype == (np.uint16 if rectify else np.uint8) and np.array_equal(a, b)
    assert got[0][1].flags.writeable  # handed on like a decoded frame (the report draws on the first one)
    assert stats == expected_stats and stats.decoded == 12


def test_undecodable_frames_are_counted_by_the_worker(tmp_path):
    bag = write_session(tmp_path / "junk", n_frames=10, junk_at=4)
    stats = FrameStats()
    got = list(worker_frames(bag, stats))
    assert len(got) == 9
    assert stats.undecodable == 1 and "frame 4" in stats.errors[0]


def test_missing_camera_info_is_the_callers_bag_error(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=3)
    with SessionBag(bag) as s:
        images = [(raw, conn.msgtype) for _, _, raw, conn in s.messages([s.image_topic])]
        topic = s.image_topic
    from bladevib_ros.io.bag import TYPESTORE, open_writer

    nocal = tmp_path / "nocal"
    writer = open_writer(nocal)
    conn = writer.add_connection(topic, images[0][1], typestore=TYPESTORE)
    for i, (raw, _) in enumerate(images):
        writer.write(conn, 1_700_000_000_000_000_000 + i, raw)
    writer.close()
    with pytest.raises(BagError, match="has no /camera/camera_info"):
        list(worker_frames(nocal, FrameStats()))


def test_a_truncated_bag_is_the_callers_bag_error_and_leaves_no_worker(tmp_path):
    bag = copy_bag(session(), tmp_path / "truncated")
    truncate_file(storage_files(bag)[0], 0.5)
    with pytest.raises(BagError, match="cannot open bag"):
        list(worker_frames(bag, FrameStats()))
    assert not _decoder_children()


def test_closing_early_stops_the_worker(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=20)
    frames = worker_frames(bag, FrameStats())
    next(frames)
    assert len(_decoder_children()) == 1
    assert AHEAD_FRAMES < 19
    time.sleep(1.0)  # the reader thread fills its queue and waits on it
    frames.close()
    assert not _decoder_children()
    assert not [t for t in threading.enumerate() if t.name == READER_THREAD]


def test_a_worker_that_dies_is_a_bag_error_after_the_frames_it_sent(tmp_path):
    import signal

    bag = tiny_bag(tmp_path / "bag", n_frames=20)
    frames = worker_frames(bag, FrameStats())
    got = [next(frames)]
    (pid,) = _decoder_children()
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(BagError, match="ended without a result"):
        for item in frames:  # what was already in the pipe still arrives
            got.append(item)
    assert got and len(got) < 20
    assert not _decoder_children()
