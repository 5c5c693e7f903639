"""Scene files (``config/scenes/<name>.yaml``): schema, defaults, validation.

A scene is a YAML mapping; every key has a default here, so a scene file
only states what differs (it may name a ``base`` scene to start from). Lengths
are metres unless the key says otherwise (``_mm``, ``_px``), times seconds,
angles degrees. The render world is the nominal camera optical frame (x
right, y down, z forward); the UAV hovers at its origin, looking at the blade
plane ``z = stand_off_m``.
"""
from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

import yaml

from bladevib_ros.errors import InputError
from bladevib_ros.sim.version import SIM_VERSION

#: hover spectra fitted by drift.fit_hover_log to the real ArduCopter hover log
HOVER_SPECTRA = {
    "north_m": {"rms": 0.10705, "corner_hz": 0.1839, "slope": 4.893, "band_rms": 0.00213},
    "east_m": {"rms": 0.09928, "corner_hz": 0.206, "slope": 5.457, "band_rms": 0.00483},
    "down_m": {"rms": 0.0318, "corner_hz": 0.02, "slope": 2.211, "band_rms": 0.0},
    "roll_deg": {"rms": 1.37465, "corner_hz": 0.5938, "slope": 3.856, "band_rms": 0.23662},
    "pitch_deg": {"rms": 0.63255, "corner_hz": 0.627, "slope": 4.263, "band_rms": 0.0254},
    "yaw_deg": {"rms": 0.16223, "corner_hz": 0.1681, "slope": 2.522, "band_rms": 0.04408},
}

EDGEWISE_MODES = [
    {"frequency_hz": 2.58, "damping_ratio": 0.010, "order": 1, "free_mm": 40.0, "ambient_rms_mm": 6.0},
    {"frequency_hz": 11.36, "damping_ratio": 0.012, "order": 2, "free_mm": 8.0, "ambient_rms_mm": 1.5},
    {"frequency_hz": 22.3, "damping_ratio": 0.015, "order": 3, "free_mm": 3.0, "ambient_rms_mm": 0.6},
]

DEFAULTS: dict = {
    "name": "unnamed",
    "description": "",
    "seed": 1,
    "fps": 60.0,
    "duration_s": 30.0,
    "width": 1280,
    "height": 720,
    "t0_unix_s": 1_700_000_000.0,  # first capture time (Unix epoch)
    "measure_axis": "x",
    "view": "edgewise",
    "stand_off_m": 10.0,  # camera to blade plane
    "camera": {
        "hfov_deg": 60.0,  # gives fx = fy = (width/2) / tan(hfov/2)
        "principal_offset_px": [3.2, -2.1],
        "distortion": [-0.12, 0.05, 0.0004, -0.0003, 0.0],  # plumb_bob k1 k2 p1 p2 k3
        "heading_deg": 35.0,  # UAV heading (NED) while looking at the blade
        "altitude_m": 60.0,  # above the EKF origin
    },
    "blade": {  # blade pointing down (angle 0) from a root above the image
        "length_m": 13.0,
        "root_xy_m": [0.4, -10.4],  # root position in the blade plane (x right, y down)
        "angle_deg": 3.0,  # span direction from straight down, towards +x
        "chord_root_m": 1.6,
        "chord_tip_m": 0.45,
        "leading_fraction": 0.35,  # part of the chord on the leading-edge (-x) side of the span axis
        "edge_blur_px": 0.6,  # optical edge spread (Gaussian sigma) at the nominal stand-off
        "brightness": 0.68,
        "soiling": 0.012,  # faint large-scale texture amplitude, away from the edges
        "spots_per_m": 14.0,  # erosion pits / debris (Gaussian, 1-2 px) per metre of span, mostly near the LE
    },
    "tower": {
        "x_m": -3.4,  # tower axis in the tower plane
        "diameter_m": 2.6,
        "depth_offset_m": 0.25,  # tower plane behind the blade plane
        "brightness": 0.62,
        "features": 26,  # natural features (stains, bolts) besides F1/F2
        "flanges_y_m": [-1.2, 2.9],
    },
    "background": {"kind": "sky", "depth_m": 400.0, "brightness": 0.92, "gradient": 0.1,
                   "contrast": 0.35},
    "modes": copy.deepcopy(EDGEWISE_MODES),
    "excitation": {"release_s": 0.5, "ambient": True, "free_decay": True},
    "drift": {"spectra": copy.deepcopy(HOVER_SPECTRA), "position_gain": 1.0, "attitude_gain": 1.0,
              "forward_gain": 0.5},
    "mount": {"kind": "gimballed", "stabilisation_residual": 0.03, "yaw_follow_s": 2.0, "pitch_deg": 0.0},
    "illumination": {"ramps": [], "flicker_amplitude": 0.0, "flicker_hz": 0.0, "vignetting": 0.08},
    "sensor": {"exposure_s": 0.004, "blur_samples": 2, "read_noise_dn": 0.8, "shot_noise_gain": 0.008,
               "jpeg_quality": 85, "full_scale": 235.0},
    "timing": {"capture_jitter_s": 0.0003, "stamp_noise_s": 0.0001, "drop_probability": 0.003,
               "bag_latency_s": 0.012},
    "telemetry": {"enabled": True, "boot_offset_s": 734.25, "gimbal_boot_offset_s": 731.62, "clock_drift_ppm": 35.0,
                  "latency_s": 0.018, "latency_jitter_s": 0.004, "unix_offset_s": -0.0042,
                  "rates_hz": {"ATTITUDE": 50, "LOCAL_POSITION_NED": 30, "GIMBAL_DEVICE_ATTITUDE_STATUS": 25,
                               "DISTANCE_SENSOR": 20, "SYSTEM_TIME": 2, "HEARTBEAT": 1},
                  "attitude_noise_deg": 0.05, "attitude_bias_deg": [0.15, -0.1, 0.8],
                  "position_noise_m": 0.02, "position_bias_m": [0.3, -0.2, 0.1],
                  "range_noise_m": 0.03, "gimbal_noise_deg": 0.02},
    "points": {"blade_spans_m": [8.2, 9.15, 10.1, 11.05, 12.0],  # from the root, along the leading edge
               "blade_size_px": 32, "fixed_size_px": 48,
               "fixed_xy_m": [[-2.95, -1.6], [-2.95, 1.9]]},  # F1, F2 in the tower plane
}


class SceneError(InputError):
    """A scene file that cannot be rendered."""


def _merge(base: dict, update: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in update.items():
        if key not in base:
            raise SceneError(f"unknown scene key {where}{key!r}")
        if isinstance(base[key], dict) and key not in ("spectra", "rates_hz"):
            if not isinstance(value, dict):
                raise SceneError(f"scene key {where}{key} must be a mapping")
            out[key] = _merge(base[key], value, f"{where}{key}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read(path: Path) -> dict:
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise SceneError(f"{path}: not valid YAML: {exc}".splitlines()[0]) from None
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: a scene must be a mapping")
    return doc


def resolve_scene_path(scene: str | Path) -> Path:
    """A path, or the name of a bundled scene (``config/scenes/<name>.yaml``).

    A scene's ``base`` is looked up beside it first, then among the bundled ones.
    """
    path = Path(scene)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    from bladevib_ros.paths import config_dir

    return config_dir() / "scenes" / f"{scene}.yaml"


def load_scene(scene: str | Path | dict, **overrides) -> dict:
    """The full scene (defaults merged with the file's keys, then ``overrides``)."""
    if isinstance(scene, dict):
        doc, folder = copy.deepcopy(scene), None
    else:
        path = resolve_scene_path(scene)
        doc, folder = _read(path), path.parent
    chain = [doc]
    while "base" in chain[-1]:
        base = str(chain[-1].pop("base"))
        local = folder / f"{base}.yaml" if folder is not None else None
        chain.append(_read(local if local is not None and local.is_file() else resolve_scene_path(base)))
        if len(chain) > 8:
            raise SceneError("scene 'base' chain is too deep (cycle?)")
    merged = DEFAULTS
    for layer in reversed(chain):
        merged = _merge(merged, layer)
    merged = _merge(merged, overrides)
    validate(merged)
    return merged


def validate(s: dict) -> None:
    def need(cond: bool, text: str) -> None:
        if not cond:
            raise SceneError(text)

    need(s["fps"] > 0 and s["duration_s"] > 0, "fps and duration_s must be positive")
    need(16 <= s["width"] <= 8192 and 16 <= s["height"] <= 8192, "width/height out of range")
    need(s["measure_axis"] in ("x", "y"), "measure_axis must be x or y")
    need(s["stand_off_m"] > 1.0, "stand_off_m must exceed 1 m")
    need(len(s["camera"]["distortion"]) == 5, "camera.distortion needs 5 plumb_bob coefficients")
    need(s["background"]["kind"] in ("sky", "cluttered"), "background.kind must be sky or cluttered")
    need(s["mount"]["kind"] in ("gimballed", "hard_mounted"), "mount.kind must be gimballed or hard_mounted")
    need(len(s["modes"]) >= 1, "a scene needs at least one mode")
    for m in s["modes"]:
        need(m.get("frequency_hz", 0) > 0 and 0 < m.get("damping_ratio", 0) < 0.5,
             f"mode {m}: frequency_hz > 0 and 0 < damping_ratio < 0.5 required")
        need(m.get("order", 1) in (1, 2, 3, 4), f"mode {m}: order must be 1..4 (cantilever shape)")
    spans = s["points"]["blade_spans_m"]
    need(1 <= len(spans) <= 50 and all(0 < v <= s["blade"]["length_m"] for v in spans),
         "points.blade_spans_m: 1 to 50 spans inside the blade")
    need(len(s["points"]["fixed_xy_m"]) in (0, 2), "points.fixed_xy_m: none or two fixed points")
    need(s["sensor"]["blur_samples"] >= 1, "sensor.blur_samples must be >= 1")


def scene_hash(scene: dict) -> str:
    """Content hash of a full scene (cache key); code version included."""
    text = json.dumps({"v": SIM_VERSION, "scene": scene}, sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
