"""A bag's frames decoded and rectified as ``undistort`` does, here or in a worker process.

JPEG decoding and rectification hold the GIL, so a thread does not overlap them with
tracking: :func:`worker_frames` runs the same :func:`bag_frames` in a child process and
hands the frames over a pipe, so decoding runs on the second core while the caller
tracks. The frames are the same arrays bit for bit.

The tracker's frames are rectified as 16 bits (mono8 x 257, the same [0, 1] scale), as the live
``undistort`` publishes them. Rectifying resamples the image; rounding the result to 8 bits again
puts a rounding pattern on it that moves with the content against the pixel grid, which a
sub-pixel tracker reads as motion (a bias across a faint blade edge over clutter: the tracker
alone from 8- and 16-bit frames in docs/bench/tracking.md).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from bladevib_ros.core.camera import CameraModel, Rectifier
from bladevib_ros.errors import InputError
from bladevib_ros.io.bag import BagError, FrameStats, SessionBag, camera_info_of
from bladevib_ros.io.images import mono8_to_mono16


def bag_frames(session: SessionBag, rectify: bool = True, mono16: bool = False) -> Iterator[tuple[int, np.ndarray]]:
    """(stamp_ns, image) of a bag's decodable frames, rectified to the camera matrix P (as ``undistort``).

    ``mono16``: rectified as uint16 (mono8 x 257, the interpolated values kept: the tracker's frames);
    False: mono8 (for 8-bit consumers such as OpenCV's LK). A frame not rectified stays mono8.
    """
    info = session.camera_info()
    if info is None and rectify:
        raise BagError(f"bag {session.path} has no {camera_info_of(session.require_image_topic())} "
                       f"(the CameraInfo of {session.image_topic}): cannot undistort "
                       "(record it, give --camera-info-topic, or calibrate)")
    rectifier = Rectifier(CameraModel.from_camera_info(info)) if rectify else None
    for frame in session.frames():
        if rectifier is None:
            yield frame.stamp_ns, frame.mono8
        else:
            yield frame.stamp_ns, rectifier.rectify(mono8_to_mono16(frame.mono8) if mono16 else frame.mono8)


def as_mono8(frame: np.ndarray) -> np.ndarray:
    """A 16-bit rectified frame (mono8 x 257) rounded to mono8, round(v / 257) (not ``v >> 8``: that adds 1 where
    v mod 257 + v // 257 >= 256, a pattern of bright pixels); a mono8 frame as it is. For 8-bit consumers only."""
    if frame.dtype != np.uint16:
        return frame
    return ((frame.astype(np.uint32) + 128) // 257).astype(np.uint8)


# One record per message on the worker's stdout: a header (kind, stamp_ns, height, width, payload bytes),
# then the payload: a frame's mono8 or uint16 pixels (their size says which), or for "end"/"error" a JSON document. Plain bytes, not
# pickles: nothing that crosses the pipe can execute code.
_HEADER = struct.Struct("<cqIIQ")


def _write(out: BinaryIO, kind: bytes, payload: bytes, stamp_ns: int = 0, shape: tuple[int, int] = (0, 0)) -> None:
    out.write(_HEADER.pack(kind, stamp_ns, shape[0], shape[1], len(payload)))
    out.write(payload)


def _read_exact(pipe: BinaryIO, n: int) -> bytearray:
    """``n`` bytes from the pipe into a writable buffer (frames are handed on as writable arrays)."""
    data = bytearray(n)
    if pipe.readinto(data) != n:
        raise EOFError
    return data


def _produce(bag_dir: str, rectify: bool, out: BinaryIO, camera: tuple[str | None, str | None] = (None, None)) -> None:
    """Worker: every frame of :func:`bag_frames` (16-bit) to ``out``, then the FrameStats ("E") or the error ("X")."""
    try:
        with SessionBag(bag_dir, *camera) as session:
            for stamp_ns, grey in bag_frames(session, rectify, mono16=True):
                _write(out, b"F", np.ascontiguousarray(grey).tobytes(), stamp_ns, grey.shape)
            _write(out, b"E", json.dumps(asdict(session.frame_stats)).encode())
    except InputError as exc:
        _write(out, b"X", json.dumps({"message": str(exc)}).encode())
    out.flush()


AHEAD_FRAMES = 8  # frames the worker may decode ahead of the caller (a 64 KB pipe alone holds none of 720p)
READER_THREAD = "bladevib-frame-reader"


def worker_frames(bag_dir: str | Path, stats: FrameStats, rectify: bool = True,
                  camera: tuple[str | None, str | None] = (None, None)) -> Iterator[tuple[int, np.ndarray]]:
    """:func:`bag_frames` (``mono16``) of ``bag_dir`` computed by a :class:`DecoderWorker` started at the first frame asked for.

    ``stats`` receives the worker's :class:`FrameStats` once the bag is read to its end. Closing the
    iterator early stops the worker.
    """
    with DecoderWorker(bag_dir, rectify, camera) as worker:
        yield from worker.frames(stats)


class DecoderWorker:
    """A worker process decoding (and rectifying, to 16 bits) a bag's frames, started at construction.

    Started before the caller's own start-up (imports, telemetry, the bag's index), it has its first
    frames ready when tracking begins instead of starting then. The worker is ``python -m
    bladevib_ros.io.rectified`` (not multiprocessing, which re-imports the caller's main module) writing
    to a pipe; a thread here reads it into a queue of :data:`AHEAD_FRAMES` (the read waits without the
    GIL), so that a slow frame on either side does not stall the other. Bad input found by the worker (a
    corrupt bag, no camera_info) is raised by :meth:`frames` as a :class:`BagError` with the worker's
    message, after the frames before it; a worker that dies (its traceback is on stderr) is a
    :class:`BagError` too. ``camera``: (image topic, camera_info topic) as :class:`SessionBag` takes them.
    Use it as a context manager (or call :meth:`close`): that stops the worker and the thread.
    """

    def __init__(self, bag_dir: str | Path, rectify: bool = True, camera: tuple[str | None, str | None] = (None, None)):
        self.bag_dir = bag_dir
        cmd = [sys.executable, "-m", "bladevib_ros.io.rectified", str(bag_dir)] + ([] if rectify else ["--raw"])
        cmd += [a for flag, topic in zip(("--image-topic", "--camera-info-topic"), camera) if topic for a in (flag, topic)]
        # its own session: a Ctrl-C in the terminal reaches the caller alone, which stops the worker (close), so the
        # worker never dies of it half-way through its imports with a traceback; a caller that dies leaves it a
        # broken pipe, which ends it
        self._worker = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, start_new_session=True)
        self._records: queue.Queue = queue.Queue(maxsize=AHEAD_FRAMES)
        self._reader = threading.Thread(target=_read_records, args=(self._worker.stdout, self._records),
                                        name=READER_THREAD, daemon=True)
        self._reader.start()

    def __enter__(self) -> DecoderWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def frames(self, stats: FrameStats) -> Iterator[tuple[int, np.ndarray]]:
        """(stamp_ns, uint16 rectified or mono8 raw) of every decodable frame; ``stats`` is filled at the end of the bag."""
        try:
            while True:
                record = self._records.get()
                if record is None:
                    raise BagError(f"the frame decoder of {self.bag_dir} ended without a result "
                                   f"(exit code {self._worker.wait()})")
                kind, stamp_ns, h, w, payload = record
                if kind == b"F":
                    yield stamp_ns, np.frombuffer(payload, np.uint8 if len(payload) == h * w else np.uint16).reshape(h, w)
                elif kind == b"E":
                    done = FrameStats(**json.loads(payload))
                    stats.decoded, stats.undecodable, stats.errors = done.decoded, done.undecodable, done.errors
                    return
                else:
                    raise BagError(json.loads(payload)["message"])
        finally:
            self.close()

    def close(self) -> None:
        """Stop the worker (if it still runs) and the reader thread; again, nothing happens."""
        if self._worker.poll() is None:
            self._worker.kill()
        while self._reader.is_alive():  # it may wait on a full queue: empty it until the killed pipe ends its loop
            while not self._records.empty():
                self._records.get_nowait()
            self._reader.join(0.01)
        self._worker.stdout.close()
        self._worker.wait()


def _read_records(pipe: BinaryIO, records: queue.Queue) -> None:
    """Reader thread: the worker's records into ``records`` until the last one; None if the pipe ends first."""
    try:
        while True:
            kind, stamp_ns, h, w, size = _HEADER.unpack(_read_exact(pipe, _HEADER.size))
            records.put((kind, stamp_ns, h, w, _read_exact(pipe, size)))
            if kind != b"F":
                return
    except (EOFError, OSError, ValueError):
        records.put(None)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="decode (and rectify) a bag's frames to stdout, for worker_frames")
    parser.add_argument("bag_dir")
    parser.add_argument("--raw", action="store_true", help="do not rectify")
    parser.add_argument("--image-topic")
    parser.add_argument("--camera-info-topic")
    args = parser.parse_args(argv)
    # one core is the caller's (tracking): OpenCV's thread pool here would take it from it, for ~20 % less wall time
    # of decoding that the caller waits for anyway
    cv2.setNumThreads(1)
    try:
        _produce(args.bag_dir, not args.raw, sys.stdout.buffer, (args.image_topic, args.camera_info_topic))
    except BrokenPipeError:  # the caller stopped reading (it ended, or failed: it says why)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)


if __name__ == "__main__":
    main()
