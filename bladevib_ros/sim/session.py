"""Generate a complete synthetic inspection session (a bag directory, interfaces §1).

:func:`generate_session` writes the mcap bag (``/camera/image_raw/compressed`` mono8 JPEG
and ``/camera/camera_info`` per frame, stamps = capture time), ``telemetry.tlog``
(:mod:`bladevib_ros.sim.telemetry`), ``points.yaml``, ``ground_truth.csv`` (mm),
``track_truth.csv`` (rectified px) and ``scene.yaml`` (the true modes and derived facts).
Everything follows from the scene and its seed: the same scene gives the same bytes.
:func:`ensure_session` caches sessions by content hash.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from bladevib_ros.core.types import PointsConfig, PointSpec
from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, TYPESTORE, open_writer
from bladevib_ros.io.points import dump_points
from bladevib_ros.sim.dynamics import ModalResponse
from bladevib_ros.sim.platform import Platform
from bladevib_ros.sim.render import Renderer
from bladevib_ros.sim.scene import SceneError, load_scene, scene_hash
from bladevib_ros.sim.telemetry import write_tlog

FRAME_ID = "camera_optical_frame"
_STREAMS = ("drift", "modal", "texture", "timing", "noise", "telemetry")


def _rngs(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators per component, so e.g. noise does not change the drift."""
    return {name: np.random.default_rng([int(seed), k]) for k, name in enumerate(_STREAMS)}


class Session:
    """A scene's world, motion, renderer and truth (no files written)."""

    def __init__(self, scene: dict, supersample: int = 4):
        self.scene = scene
        self.rng = _rngs(scene["seed"])
        self.platform = Platform(scene, self.rng["drift"])
        self.modal = ModalResponse(scene["modes"], scene["excitation"], scene["duration_s"], self.rng["modal"])
        self.renderer = Renderer(scene, self.platform, self.modal, self.rng["texture"], supersample)
        self.camera = self.renderer.camera
        blade = self.renderer.blade
        self.spans_m = np.asarray(scene["points"]["blade_spans_m"], float)
        self.blade_ids = [f"P{i + 1}" for i in range(len(self.spans_m))]
        self.fixed_ids = [f"F{i + 1}" for i in range(len(scene["points"]["fixed_xy_m"]))]
        self._edge_xy = blade.leading_edge_xy(self.spans_m)
        self._fixed_xyz = np.array([[*xy, self.renderer.tower.depth_m] for xy in scene["points"]["fixed_xy_m"]]).reshape(-1, 3)

    # -- timing -------------------------------------------------------------
    def frame_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Capture times (s from the first frame) and header stamps (ns) of the frames kept."""
        tim, fps = self.scene["timing"], float(self.scene["fps"])
        rng = self.rng["timing"]
        n = int(round(self.scene["duration_s"] * fps))
        t = np.arange(n) / fps + np.clip(rng.normal(0, tim["capture_jitter_s"], n), -0.3 / fps, 0.3 / fps)
        t[0] = 0.0
        keep = rng.uniform(size=n) >= float(tim["drop_probability"])
        keep[0] = True  # the first frame defines the reference
        stamp_s = t + rng.normal(0, tim["stamp_noise_s"], n)
        stamp_s[0] = 0.0
        t0_ns = int(round(float(self.scene["t0_unix_s"]) * 1e9))
        return t[keep], t0_ns + np.round(stamp_s[keep] * 1e9).astype(np.int64)

    # -- truth --------------------------------------------------------------
    def blade_points_world(self, t_s: np.ndarray) -> np.ndarray:
        """[n_t, n_blade, 3] world positions of the blade points (deflected leading edge)."""
        u_m = self.modal.deflection_mm(t_s, self.spans_m / self.renderer.blade.length_m) / 1000.0
        xy = self._edge_xy[None] + u_m[..., None] * self.renderer.blade.e_chord
        return np.concatenate([xy, np.full(xy.shape[:2] + (1,), self.renderer.blade.depth_m)], -1)

    def track_truth(self, t_s: np.ndarray) -> np.ndarray:
        """[n_t, n_points, 2] rectified pixel positions of P1..Pn, F1..Fm at capture times."""
        centre, r = self.platform.camera_pose(t_s)
        world = np.concatenate([self.blade_points_world(t_s), np.broadcast_to(self._fixed_xyz, (len(t_s),) + self._fixed_xyz.shape)], 1)
        cam = np.einsum("tji,tpj->tpi", r, world - centre[:, None, :])  # R^T (X - c)
        return self.camera.project(cam)

    def displacement_mm(self, t_s: np.ndarray) -> np.ndarray:
        """[n_t, n_blade, 2] displacement since t_s[0] along the first frame's rectified image axes."""
        pts = self.blade_points_world(t_s)
        _, r = self.platform.camera_pose(t_s[:1])
        return 1000.0 * (pts - pts[:1]) @ r[0][:, :2]  # components along camera x, y

    def aliased_modes(self) -> list[dict]:
        """Modes at or above the Nyquist frequency, with the frequency they alias to in the images."""
        fps = float(self.scene["fps"])
        return [{"frequency_hz": float(m["frequency_hz"]),
                 "apparent_hz": round(abs(m["frequency_hz"] - fps * round(m["frequency_hz"] / fps)), 6)}
                for m in self.scene["modes"] if m["frequency_hz"] >= fps / 2]

    def mode_shapes(self) -> list[dict]:
        """True modes below the Nyquist frequency, shapes along measure_axis at the blade points (max abs 1)."""
        axis = 0 if self.scene["measure_axis"] == "x" else 1
        _, r = self.platform.camera_pose([0.0])
        along = float(np.append(self.renderer.blade.e_chord, 0.0) @ r[0][:, axis])
        phi = self.modal.shapes(self.spans_m / self.renderer.blade.length_m) * along
        out = []
        nyquist_hz = float(self.scene["fps"]) / 2
        for k, m in sorted(enumerate(self.scene["modes"]), key=lambda km: km[1]["frequency_hz"]):
            if m["frequency_hz"] >= nyquist_hz:
                continue  # not identifiable from these images: listed under aliased_modes
            v = phi[:, k] / np.max(np.abs(phi[:, k]))
            out.append({"frequency_hz": float(m["frequency_hz"]), "damping_ratio": float(m["damping_ratio"]),
                        "order": int(m.get("order", k + 1)),
                        "shape": {pid: round(float(x), 6) for pid, x in zip(self.blade_ids, v)}})
        return out

    # -- images -------------------------------------------------------------
    def illumination_gain(self, t_s: float) -> float:
        ill = self.scene["illumination"]
        g = 1.0
        for ramp in ill["ramps"]:  # smoothstep from 1 to factor over duration_s
            x = np.clip((t_s - float(ramp["start_s"])) / float(ramp["duration_s"]), 0, 1)
            g *= 1 + (float(ramp["factor"]) - 1) * x * x * (3 - 2 * x)
        if ill["flicker_amplitude"]:
            g *= 1 + float(ill["flicker_amplitude"]) * np.sin(2 * np.pi * float(ill["flicker_hz"]) * t_s)
        return float(g)

    def vignetting(self) -> np.ndarray:
        h, w = self.camera.height, self.camera.width
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((u - self.camera.K[0, 2]) ** 2 + (v - self.camera.K[1, 2]) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        return (1 - float(self.scene["illumination"]["vignetting"]) * r2).astype(np.float32)

    def frame(self, t_s: float, index: int, vignette: np.ndarray) -> np.ndarray:
        """The mono8 image captured at ``t_s``: exposure, gain, vignetting, sensor noise."""
        sensor = self.scene["sensor"]
        dn = cv2.multiply(self.renderer.exposure(t_s), vignette, scale=float(sensor["full_scale"]) * self.illumination_gain(t_s))
        read, shot = float(sensor["read_noise_dn"]), float(sensor["shot_noise_gain"])
        if read > 0 or shot > 0:
            # sigma^2 = read^2 + gain * DN (Gaussian approximation of read + shot noise);
            # OpenCV's RNG seeded per frame: 3x faster than numpy's and deterministic
            cv2.setRNGSeed((int(self.scene["seed"]) * 1_000_003 + index) % 2**31)
            noise = np.empty_like(dn)
            cv2.randn(noise, 0.0, 1.0)
            dn += cv2.sqrt(cv2.max(dn, 0.0) * shot + read * read) * noise
        np.clip(dn, 0, 255, out=dn)
        return cv2.convertScaleAbs(dn)  # rounds to nearest and saturates, like the camera's ADC


def _camera_info(cam, stamp_ns: int):
    t = TYPESTORE.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=FRAME_ID)
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return t["sensor_msgs/msg/CameraInfo"](header=header, height=cam.height, width=cam.width, distortion_model="plumb_bob",
                                            d=np.asarray(cam.D, float), k=cam.K.ravel().astype(float), r=np.eye(3).ravel(),
                                            p=cam.P.ravel().astype(float), binning_x=0, binning_y=0, roi=roi)


def _compressed(jpeg: np.ndarray, stamp_ns: int):
    t = TYPESTORE.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=FRAME_ID)
    return t["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=jpeg)


def _write_csv(path: Path, header: list[str], t_s: np.ndarray, values: np.ndarray, digits: int) -> None:
    rows = np.column_stack([t_s, values.reshape(len(t_s), -1)])
    fmt = ["%.9f"] + [f"%.{digits}f"] * (rows.shape[1] - 1)
    np.savetxt(path, rows, fmt=fmt, delimiter=",", header=",".join(header), comments="")


def generate_session(scene: str | Path | dict, out_dir: str | Path, progress=None, storage: str = "mcap",
                     **overrides) -> dict:
    """Render a scene into a new bag directory ``out_dir`` (``storage`` mcap or sqlite3); returns a summary.

    Files in ``out_dir``:

    - the mcap bag: ``/camera/image_raw/compressed`` (mono8 JPEG, header stamp = capture time,
      Unix epoch) and ``/camera/camera_info`` (plumb_bob K, D, R = I, P = [K | 0]) per frame;
    - ``telemetry.tlog``;
    - ``points.yaml``: blade points P1..Pn on the leading edge, F1/F2 on the tower, at their
      true positions in the rectified first frame;
    - ``ground_truth.csv``: ``t,P1_dx_mm,P1_dy_mm,...`` displacement of each blade point on the
      structure since the first frame, along the rectified first frame's image axes;
    - ``track_truth.csv``: ``t,P1_x,P1_y,...,F1_x,F1_y,...`` true rectified pixel positions of
      every point in every image (pose and deflection at the centre of the exposure);
    - ``scene.yaml``: the true modes (``modes``: frequency, damping, shape along
      ``measure_axis`` normalised to max abs 1), fps, duration_s, measure_axis, stand_off_m and
      derived facts (mm per pixel at the blade and the tower, drift magnitudes, frames
      dropped) at the top level; the full scene definition under ``scene``.
    """
    scene = load_scene(scene, **overrides)
    out_dir = Path(out_dir)
    if out_dir.exists():
        raise SceneError(f"output directory already exists: {out_dir}")
    start = time.perf_counter()
    ses = Session(scene)
    cam = ses.camera
    t_s, stamps_ns = ses.frame_times()
    truth_px = ses.track_truth(t_s)
    disp_mm = ses.displacement_mm(t_s)
    jpeg_q = [cv2.IMWRITE_JPEG_QUALITY, int(scene["sensor"]["jpeg_quality"])]
    latency_ns = int(float(scene["timing"]["bag_latency_s"]) * 1e9)
    vignette = ses.vignetting()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # per-call threading loses to its own overhead on small ROIs and shared cores
    writer = open_writer(out_dir, storage)
    try:
        img_conn = writer.add_connection(COMPRESSED_TOPIC, "sensor_msgs/msg/CompressedImage", typestore=TYPESTORE)
        info_conn = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
        for i, (t, stamp) in enumerate(zip(t_s, stamps_ns)):
            img = ses.frame(float(t), i, vignette)
            ok, buf = cv2.imencode(".jpg", img, jpeg_q)
            recv = int(stamp) + latency_ns
            writer.write(info_conn, recv, TYPESTORE.serialize_cdr(_camera_info(cam, int(stamp)), "sensor_msgs/msg/CameraInfo"))
            writer.write(img_conn, recv, TYPESTORE.serialize_cdr(_compressed(buf.ravel(), int(stamp)), "sensor_msgs/msg/CompressedImage"))
            if progress is not None and i % 100 == 0:
                progress(i, len(t_s))
    finally:
        writer.close()
        cv2.setNumThreads(threads)
    render_s = time.perf_counter() - start

    stamp_s = stamps_ns / 1e9
    ids = ses.blade_ids + ses.fixed_ids
    _write_csv(out_dir / "ground_truth.csv", ["t"] + [f"{p}_{a}_mm" for p in ses.blade_ids for a in ("dx", "dy")], stamp_s, disp_mm, 6)
    _write_csv(out_dir / "track_truth.csv", ["t"] + [f"{p}_{a}" for p in ids for a in ("x", "y")], stamp_s, truth_px, 6)

    pts = scene["points"]
    def size(pid: str) -> int:
        return int(pts["blade_size_px" if pid.startswith("P") else "fixed_size_px"])

    specs = [PointSpec(pid, "blade" if pid.startswith("P") else "fixed", float(x), float(y), size(pid), size(pid))
             for pid, (x, y) in zip(ids, truth_px[0])]
    fixed = np.asarray(pts["fixed_xy_m"], float).reshape(-1, 2)
    ref_mm = float(np.linalg.norm(fixed[1] - fixed[0]) * 1000) if len(fixed) == 2 else None
    cfg = PointsConfig(tuple(specs), scene["measure_axis"], reference_length_mm=ref_mm,
                       mm_per_px=None if ref_mm else 1000 * ses.renderer.blade.depth_m / cam.K[0, 0])
    (out_dir / "points.yaml").write_text(dump_points(cfg))

    counts = write_tlog(out_dir / "telemetry.tlog", scene, ses.platform, ses.rng["telemetry"]) if scene["telemetry"]["enabled"] else {}

    # drift magnitudes: image motion of the fixed points and change of their distance (scale)
    fixed_px = truth_px[:, len(ses.blade_ids):]
    drift_px = float(np.max(np.linalg.norm(fixed_px - fixed_px[:1], axis=-1))) if fixed_px.size else float("nan")
    scale = np.linalg.norm(fixed_px[:, 1] - fixed_px[:, 0], axis=-1) / np.linalg.norm(fixed_px[0, 1] - fixed_px[0, 0]) if len(fixed) == 2 else np.array([1.0])
    n_nominal = int(round(scene["duration_s"] * scene["fps"]))
    truth = {
        "modes": ses.mode_shapes(),
        "aliased_modes": ses.aliased_modes(),
        "fps": float(scene["fps"]), "duration_s": float(scene["duration_s"]),
        "measure_axis": scene["measure_axis"], "stand_off_m": float(scene["stand_off_m"]),
        "width": int(cam.width), "height": int(cam.height),
        "mm_per_px_blade": round(1000 * ses.renderer.blade.depth_m / cam.K[0, 0], 6),
        "mm_per_px_fixed": round(1000 * ses.renderer.tower.depth_m / cam.K[0, 0], 6),
        "reference_length_mm": ref_mm,
        "frames_written": int(len(t_s)), "frames_dropped": n_nominal - int(len(t_s)),
        "max_image_drift_px": round(drift_px, 3), "max_scale_change": round(float(np.max(np.abs(scale - 1))), 5),
        "point_spans_m": {pid: float(s) for pid, s in zip(ses.blade_ids, ses.spans_m)},
        "telemetry_messages": counts,
        "scene_hash": scene_hash(scene),
    }
    # truth at the top level (modes, fps, measure_axis, ...), the full scene definition below it
    doc = json.loads(json.dumps({**truth, "scene": scene}, default=float))  # numpy scalars -> plain
    (out_dir / "scene.yaml").write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120))
    return {"out_dir": str(out_dir), "frames": int(len(t_s)), "fps": float(scene["fps"]), "render_s": render_s,
            "total_s": time.perf_counter() - start, **{k: truth[k] for k in ("max_image_drift_px", "max_scale_change")}}


def ensure_session(scene: str | Path | dict, **overrides) -> Path:
    """The bag directory of ``scene`` (+ overrides of top-level keys), generated once and cached.

    Cached in ``paths.cache_dir()/sessions/<hash>/`` where the hash covers the
    full scene and the simulator version; a concurrent generator of the same
    session simply loses the final rename and uses the winner's copy.
    """
    from bladevib_ros.paths import cache_dir

    full = load_scene(scene, **overrides)
    final = cache_dir() / "sessions" / scene_hash(full)
    if (final / "scene.yaml").is_file():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        generate_session(full, tmp)
        os.rename(tmp, final)
    except OSError:
        if not (final / "scene.yaml").is_file():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final
