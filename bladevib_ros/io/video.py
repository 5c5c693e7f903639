"""Video files through PyAV (FFmpeg): H.264 MP4 out, any FFmpeg format in, an animated WebP preview."""
from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np

from bladevib_ros.errors import InputError

# crf 23 (x264's default) shrinks a small edge motion by ~5 % (interfaces §7). With x264's "grain" tuning
# (no dead zones that round small changes away) crf 8 keeps a 0.3 px grating motion within 1.2 %, but a faint
# edge against the sky (dev_hardmount_ambient's P4, 360 frames) has its track moved by 0.29 px sd against the
# decoded frames; crf 2: 0.009 px (crf 4: 0.23), for 1.7 x the file and 1.2 x the encoding's CPU. crf 0 is
# lossless but its High 4:4:4 profile does not play in browsers.
DEFAULT_CRF = 2
# x264's fastest preset: 8 ms of CPU per 720p frame at crf 8 against veryfast's 40 (no CABAC, one reference:
# a third larger file), a 0.3 px grating's motion through it 0.982 x against veryfast's 0.976 x
DEFAULT_PRESET = "ultrafast"


def frame_rate(fps: float) -> Fraction:
    """The frame rate as the rational a container stores (29.97 -> 30000/1001)."""
    return Fraction(fps).limit_denominator(1001)


class Mp4Writer:
    """Grey (or BGR) uint8 frames -> H.264 yuv420p MP4 at a constant frame rate, one video frame per frame given."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int, crf: int = DEFAULT_CRF,
                 preset: str = DEFAULT_PRESET):
        import av

        self.path = Path(path)
        self._container = av.open(str(self.path), mode="w")
        # even sizes: 4:2:0 chroma is subsampled by two in both directions
        self.width, self.height = width - width % 2, height - height % 2
        stream = self._container.add_stream("libx264", rate=frame_rate(fps))
        stream.width, stream.height = self.width, self.height
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(crf), "preset": preset, "tune": "grain"}
        self._stream = stream
        self._time_base = 1 / frame_rate(fps)
        self._av = av
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        image = np.ascontiguousarray(image[: self.height, : self.width])
        fmt = "gray" if image.ndim == 2 else "bgr24"
        frame = self._av.VideoFrame.from_ndarray(image, format=fmt)
        frame.pts = self.frames  # in 1 / rate: without it the muxer duplicates and drops frames
        frame.time_base = self._time_base
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_webp(path: str | Path, frames: list[np.ndarray], fps: float, quality: int = 80) -> None:
    """An animated, looping WebP of grey or BGR uint8 frames (the report's and README's preview)."""
    import av

    with av.open(str(path), mode="w", format="webp") as container:
        stream = container.add_stream("libwebp_anim", rate=frame_rate(fps))
        h, w = frames[0].shape[:2]
        stream.width, stream.height = w, h
        stream.pix_fmt = "yuv420p"
        stream.options = {"quality": str(quality), "loop": "0"}
        for k, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="gray" if image.ndim == 2 else "bgr24")
            frame.pts, frame.time_base = k, 1 / frame_rate(fps)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def read_video(path: str | Path, fps: float | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(stamp_ns, mono8) of every frame of a video file; ``fps`` given: stamps are index / fps
    (for files whose container rate is wrong, as a high-speed camera's), else the file's own."""
    import av

    try:
        container = av.open(str(path))
    except (av.error.FileNotFoundError, av.error.InvalidDataError) as exc:
        raise InputError(f"cannot read video {path}: {exc}") from None
    with container:
        stream = container.streams.video[0]
        for k, frame in enumerate(container.decode(stream)):
            if fps:
                stamp_ns = int(round(k * 1e9 / fps))
            else:
                stamp_ns = int(round(float(frame.time or 0.0) * 1e9))
            yield stamp_ns, frame.to_ndarray(format="gray")


def video_fps(path: str | Path) -> float:
    """The container's average frame rate."""
    import av

    with av.open(str(path)) as container:
        rate = container.streams.video[0].average_rate
        return float(rate) if rate else 0.0
