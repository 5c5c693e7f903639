"""Camera calibration YAML as ROS's camera_info_manager and camera_calibration write it.

Keys: ``image_width``, ``image_height`` (px), ``camera_name``, ``camera_matrix`` (3x3:
fx, 0, cx, 0, fy, cy, 0, 0, 1), ``distortion_model`` (``plumb_bob``, ...),
``distortion_coefficients`` (1xN: k1, k2, p1, p2, k3, ...), ``rectification_matrix`` (3x3),
``projection_matrix`` (3x4), each matrix as ``{rows: R, cols: C, data: [...]}``.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from bladevib_ros.core.camera import CameraModel, CameraModelError


def _matrix_block(doc: dict, key: str, required: bool) -> list[float] | None:
    block = doc.get(key)
    if block is None:
        if required:
            raise CameraModelError(f"camera YAML has no {key}")
        return None
    if not isinstance(block, dict) or "data" not in block:
        raise CameraModelError(f"camera YAML {key} needs rows, cols, data")
    data = block["data"]
    if not isinstance(data, list):
        raise CameraModelError(f"camera YAML {key}.data is not a list")
    rows, cols = block.get("rows"), block.get("cols")
    if rows is not None and cols is not None and int(rows) * int(cols) != len(data):
        raise CameraModelError(f"camera YAML {key} says {rows}x{cols} but has {len(data)} values")
    try:
        return [float(v) for v in data]
    except (TypeError, ValueError):
        raise CameraModelError(f"camera YAML {key}.data has non-numeric values") from None


def parse_camera_yaml(doc) -> CameraModel:
    """A CameraModel from a parsed camera_info_manager YAML document."""
    if not isinstance(doc, dict):
        raise CameraModelError("camera YAML is not a mapping")
    try:
        width, height = int(doc["image_width"]), int(doc["image_height"])
    except (KeyError, TypeError, ValueError):
        raise CameraModelError("camera YAML needs integer image_width and image_height") from None
    d = _matrix_block(doc, "distortion_coefficients", required=False)
    r = _matrix_block(doc, "rectification_matrix", required=False)
    p = _matrix_block(doc, "projection_matrix", required=False)
    return CameraModel(width=width, height=height, K=_matrix_block(doc, "camera_matrix", required=True),
                       D=[] if d is None else d, distortion_model=str(doc.get("distortion_model", "plumb_bob")),
                       R=[1, 0, 0, 0, 1, 0, 0, 0, 1] if r is None else r, P=p,
                       name=str(doc.get("camera_name", "camera")))


def load_camera_yaml(path: str | Path) -> CameraModel:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CameraModelError(f"cannot read camera calibration {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise CameraModelError(f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    try:
        return parse_camera_yaml(doc)
    except CameraModelError as exc:
        raise CameraModelError(f"{path}: {exc}") from None


class _FlowList(list):
    """A list that YAML writes on one line, as camera_info_manager does for data."""


yaml.SafeDumper.add_representer(_FlowList, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def _block(values, rows: int, cols: int) -> dict:
    return {"rows": rows, "cols": cols, "data": _FlowList(float(v) for v in values)}


def dump_camera_yaml(model: CameraModel) -> str:
    doc = {"image_width": model.width, "image_height": model.height, "camera_name": model.name,
           "camera_matrix": _block(model.K.ravel(), 3, 3),
           "distortion_model": model.distortion_model,
           "distortion_coefficients": _block(model.D, 1, model.D.size),
           "rectification_matrix": _block(model.R.ravel(), 3, 3),
           "projection_matrix": _block(model.P.ravel(), 3, 4)}
    return yaml.safe_dump(doc, sort_keys=False)


def save_camera_yaml(model: CameraModel, path: str | Path) -> None:
    Path(path).write_text(dump_camera_yaml(model))
