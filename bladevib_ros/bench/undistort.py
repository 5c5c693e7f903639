"""Undistortion benchmark: remap frames/s at 720p and 1080p on one core, decode cost apart.

Timed: ``Rectifier.rectify`` (``cv2.remap``, float tables built once) and the jpeg
decode; baselines in the same process: ``CV_16SC2`` tables and ``cv2.undistort`` per
frame. Blurred random texture, quality 90, ``cv2.setNumThreads(1)``; medians over blocks.

Run ``python -m bladevib_ros.bench.undistort [--quick]``; writes docs/bench/undistort.md.
"""
from __future__ import annotations

import os
import time

import cv2
import numpy as np

from bladevib_ros.core.camera import CameraModel, Rectifier

SIZES = {"720p": (1280, 720), "1080p": (1920, 1080)}
TARGET_FPS = {"720p": 300.0, "1080p": 150.0}


def camera(width: int, height: int) -> CameraModel:
    """A wide-angle drone camera: fx ~ 0.8 width, barrel distortion as a GoPro-like lens at 'linear'."""
    f = 0.8 * width
    return CameraModel(width, height, [[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]],
                       [-0.25, 0.08, 0.0005, -0.0003, -0.01]).with_optimal_projection(0.0)


def scene(width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (height, width, 3)).astype(np.uint8)
    return cv2.GaussianBlur(img, (0, 0), 2.0)


def per_call_ms(fns: dict, n: int, blocks: int) -> dict[str, float]:
    """Median over ``blocks`` of the mean CPU time of ``n`` calls of each function, in ms.

    CPU time of this thread (``time.thread_time``): with one OpenCV thread the
    work runs here, and the figure is what one core spends, not how much of
    the core the other processes on a shared machine left us. The functions
    take turns within every block, so cache and memory-bandwidth contention
    falls on all of them alike. The wall-clock medians are returned too
    (``<name>:wall``).
    """
    for fn, _ in fns.values():
        fn()  # warm-up: first-touch page faults, lazy initialisation
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    wall: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(blocks):
        for name, (fn, weight) in fns.items():
            calls = max(1, round(n * weight))
            c0, w0 = time.thread_time(), time.perf_counter()
            for _ in range(calls):
                fn()
            cpu[name].append((time.thread_time() - c0) / calls)
            wall[name].append((time.perf_counter() - w0) / calls)
    out = {name: 1e3 * float(np.median(t)) for name, t in cpu.items()}
    out.update({f"{name}:wall": 1e3 * float(np.median(t)) for name, t in wall.items()})
    return out


def measure(label: str, quick: bool) -> dict[str, float]:
    width, height = SIZES[label]
    n, blocks = (20, 3) if quick else (60, 9)
    model = camera(width, height)
    colour = scene(width, height)
    mono = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    jpeg_colour = cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
    jpeg_mono = cv2.imencode(".jpg", mono, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]

    t0 = time.perf_counter()
    rect = Rectifier(model)
    build_ms = 1e3 * (time.perf_counter() - t0)
    fixed = Rectifier(model, fixed_point=True)
    half = Rectifier(model, roi=(width // 4, height // 4, width // 2, height // 2))
    maps_before = (rect._map1.ctypes.data, rect._map2.ctypes.data)
    out = per_call_ms({  # name: (function, share of n calls per block)
        "remap_float_ms": (lambda: rect.rectify(mono), 1.0),
        "remap_fixed_ms": (lambda: fixed.rectify(mono), 1.0),
        "remap_roi_quarter_ms": (lambda: half.rectify(mono), 1.0),
        "remap_bgr_ms": (lambda: rect.rectify(colour), 0.25),
        "rebuild_each_frame_ms": (lambda: cv2.undistort(mono, model.K, model.D, None, model.P33), 0.1),
        "decode_colour_jpeg_to_grey_ms": (lambda: cv2.imdecode(jpeg_colour, cv2.IMREAD_GRAYSCALE), 0.5),
        "decode_colour_jpeg_then_convert_ms": (
            lambda: cv2.cvtColor(cv2.imdecode(jpeg_colour, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY), 0.5),
        "decode_mono_jpeg_ms": (lambda: cv2.imdecode(jpeg_mono, cv2.IMREAD_GRAYSCALE), 0.5),
    }, n, blocks)
    out["build_ms"] = build_ms
    out["jpeg_kb"] = jpeg_colour.size / 1024
    # The tables are the ones built in __init__: rectify never rebuilds or reallocates them.
    assert (rect._map1.ctypes.data, rect._map2.ctypes.data) == maps_before
    return out


def _fps(ms: float) -> str:
    return f"{1e3 / ms:,.0f}"


def run(quick: bool = False) -> str:
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        results = {label: measure(label, quick) for label in SIZES}
    finally:
        cv2.setNumThreads(previous_threads)
    rows = ["| | " + " | ".join(SIZES) + " |", "|---|" + "---|" * len(SIZES)]

    def row(name, fmt):
        rows.append(f"| {name} | " + " | ".join(fmt(r) for r in results.values()) + " |")

    row("**remap mono8, float maps (node default): frames/s**",
        lambda r: f"**{_fps(r['remap_float_ms'])}** ({r['remap_float_ms']:.2f} ms)")
    row("same, wall clock on the shared machine: frames/s", lambda r: _fps(r["remap_float_ms:wall"]))
    row("target frames/s", lambda r: "")
    rows[-1] = "| target frames/s | " + " | ".join(f"≥ {TARGET_FPS[k]:.0f}" for k in SIZES) + " |"
    row("remap mono8, fixed-point `CV_16SC2` maps (baseline): frames/s",
        lambda r: f"{_fps(r['remap_fixed_ms'])} (float {r['remap_fixed_ms'] / r['remap_float_ms']:.2f}x as fast)")
    row("rebuild maps every frame (`cv2.undistort`): frames/s",
        lambda r: f"{_fps(r['rebuild_each_frame_ms'])} (built-once {r['rebuild_each_frame_ms'] / r['remap_float_ms']:.1f}x as fast)")
    row("map build, once per calibration: ms", lambda r: f"{r['build_ms']:.0f}")
    row("remap mono8, roi = centre quarter: frames/s", lambda r: _fps(r["remap_roi_quarter_ms"]))
    row("remap bgr8, float maps: frames/s", lambda r: _fps(r["remap_bgr_ms"]))
    row("jpeg size (colour, q90): kB", lambda r: f"{r['jpeg_kb']:.0f}")
    row("decode colour jpeg straight to grey (node): ms", lambda r: f"{r['decode_colour_jpeg_to_grey_ms']:.2f}")
    row("decode colour jpeg, then convert to grey (baseline): ms",
        lambda r: f"{r['decode_colour_jpeg_then_convert_ms']:.2f} "
                  f"({r['decode_colour_jpeg_then_convert_ms'] / r['decode_colour_jpeg_to_grey_ms']:.2f}x slower)")
    row("decode mono jpeg: ms", lambda r: f"{r['decode_mono_jpeg_ms']:.2f}")
    row("**decode (colour jpeg → grey) + remap: frames/s**",
        lambda r: f"**{_fps(r['decode_colour_jpeg_to_grey_ms'] + r['remap_float_ms'])}**")
    verdict = ", ".join(f"{k} {'meets' if 1e3 / results[k]['remap_float_ms'] >= TARGET_FPS[k] else 'MISSES'} "
                        f"its target" for k in SIZES)
    return ("## Undistortion (`Rectifier.rectify`, one core)\n\n"
            "One OpenCV thread (`cv2.setNumThreads(1)`); CPU time of that thread per frame (what one core "
            "spends), medians over blocks in which all variants take turns; wall clock for the default "
            f"remap too (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores during the run). "
            "Tables built once "
            "per calibration (checked: the same buffers before and after the timed frames). "
            f"Quick run: {quick}. {verdict}.\n\n" + "\n".join(rows) + "\n\n"
            "Float tables are exact; here they ran at "
            + ", ".join(f"{r['remap_fixed_ms'] / r['remap_float_ms']:.2f}x ({k})" for k, r in results.items())
            + " the speed of the fixed-point `CV_16SC2` tables, which also round the sampling position to "
            "1/32 px (OpenCV 5.1 vectorises the float path), so the node defaults to float tables "
            "(`fixed_point_maps: true` selects the others). "
            "The decode is the larger cost for compressed input: a colour jpeg decoded straight to grey "
            "skips the chroma planes.\n")


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("undistort", "Undistortion benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
