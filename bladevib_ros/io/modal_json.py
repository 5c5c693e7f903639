"""modal.json (interfaces §2): write and read identified modes.

Required keys: ``{"modes": [{"frequency_hz", "damping_ratio", "shape": {channel: v}}]}``,
modes sorted by frequency, shapes normalised to max abs 1. Extra keys
(uncertainty, SNR, MAC, windows, baseline comparison, sampling report) are
written by :meth:`ModalResult.to_dict`. NaN/inf are written as null (JSON has no NaN).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from bladevib_ros.core.modal import ModalInputError, ModalResult
from bladevib_ros.errors import InputError


class ModalJsonError(InputError):
    """A modal.json that cannot be read."""


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item"):  # numpy scalar
        return _clean(obj.item())
    return obj


def to_json(result: ModalResult | dict) -> str:
    doc = result.to_dict() if isinstance(result, ModalResult) else result
    return json.dumps(_clean(doc), indent=1)


def write_modal_json(path: str | Path, result: ModalResult | dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_json(result) + "\n")
    return path


def read_modal_json(path: str | Path) -> ModalResult:
    """Read a modal.json (ours or anyone's with the §2 keys); null numbers become NaN."""
    path = Path(path)
    if not path.is_file():
        raise ModalJsonError(f"modal.json not found: {path}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModalJsonError(f"{path}: not valid JSON ({exc})") from None
    try:
        return ModalResult.from_dict(_nulls_to_nan(doc))
    except ModalInputError as exc:
        raise ModalJsonError(f"{path}: {exc}") from None


def _nulls_to_nan(obj):
    if isinstance(obj, dict):
        return {k: (float("nan") if v is None and k not in ("track_id", "baseline") else _nulls_to_nan(v))
                for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nulls_to_nan(v) for v in obj]
    return obj
