"""Locations of the package's data (config/, bags/) without ament.

In a venv ``AMENT_PREFIX_PATH`` is unset and an editable install carries no
``data_files``, so we look beside the source tree first and fall back to the
ament share directory of a colcon install.
"""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
_SOURCE_ROOT = PACKAGE_DIR.parent


def _share_dir() -> Path | None:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "share" / "bladevib_ros"
        if candidate.is_dir():
            return candidate
    return None


def data_root() -> Path:
    """Directory that holds ``config/`` (and ``bags/`` in a source checkout)."""
    if (_SOURCE_ROOT / "config").is_dir():
        return _SOURCE_ROOT
    share = _share_dir()
    if share is None:
        raise FileNotFoundError("bladevib_ros: cannot find config/ beside the sources or in AMENT_PREFIX_PATH")
    return share


def config_dir() -> Path:
    return data_root() / "config"


def bags_dir() -> Path:
    return data_root() / "bags"


def cache_dir() -> Path:
    """Where generated sessions (simulator output) are cached."""
    env = os.environ.get("BLADEVIB_CACHE")
    path = Path(env) if env else _SOURCE_ROOT / ".cache"
    path.mkdir(parents=True, exist_ok=True)
    return path
