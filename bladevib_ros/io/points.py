"""points.yaml: the monitoring points of a session (shared interfaces §1)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from bladevib_ros.errors import InputError
from bladevib_ros.core.types import PointsConfig, PointSpec

MAX_BLADE_POINTS = 50


class PointsError(InputError):
    """points.yaml is missing, malformed or inconsistent."""


def _size(raw, point_id: str) -> tuple[int, int]:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        w = h = int(raw)
    elif isinstance(raw, (list, tuple)) and len(raw) == 2:
        w, h = (int(v) for v in raw)
    else:
        raise PointsError(f"point {point_id}: size must be a number or [w, h], got {raw!r}")
    if w < 4 or h < 4:
        raise PointsError(f"point {point_id}: size {w}x{h} px is too small (minimum 4)")
    return w, h


def parse_points(doc: dict) -> PointsConfig:
    """Validate a parsed points.yaml document and build the PointsConfig."""
    if not isinstance(doc, dict) or not isinstance(doc.get("points"), list):
        raise PointsError("points.yaml needs a 'points:' list")
    axis = doc.get("measure_axis", "x")
    if axis not in ("x", "y"):
        raise PointsError(f"measure_axis must be x or y, got {axis!r}")
    points: list[PointSpec] = []
    seen: set[str] = set()
    for i, raw in enumerate(doc["points"]):
        if not isinstance(raw, dict):
            raise PointsError(f"points[{i}] is not a mapping")
        try:
            pid = str(raw["id"])
            x, y = float(raw["x"]), float(raw["y"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PointsError(f"points[{i}] needs id, x, y: {exc}") from None
        if pid in seen:
            raise PointsError(f"duplicate point id {pid!r}")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PointsError(f"point {pid}: x, y must be finite")
        seen.add(pid)
        role = raw.get("role", "blade")
        if role not in ("blade", "fixed"):
            raise PointsError(f"point {pid}: role must be blade or fixed, got {role!r}")
        w, h = _size(raw.get("size", 32), pid)
        points.append(PointSpec(pid, role, x, y, w, h))
    cfg = PointsConfig(
        points=tuple(points),
        measure_axis=axis,
        reference_length_mm=_optional_positive(doc, "reference_length_mm"),
        mm_per_px=_optional_positive(doc, "mm_per_px"),
    )
    if not 1 <= len(cfg.blade) <= MAX_BLADE_POINTS:
        raise PointsError(f"need 1 to {MAX_BLADE_POINTS} blade points, got {len(cfg.blade)}")
    if cfg.reference_length_mm is not None and len(cfg.fixed) < 2:
        raise PointsError("reference_length_mm needs two fixed points (F1, F2)")
    return cfg


def _optional_positive(doc: dict, key: str) -> float | None:
    if doc.get(key) is None:
        return None
    value = float(doc[key])
    if not (math.isfinite(value) and value > 0):
        raise PointsError(f"{key} must be a positive number, got {doc[key]!r}")
    return value


def load_points(path: str | Path) -> PointsConfig:
    path = Path(path)
    if not path.is_file():
        raise PointsError(f"points file not found: {path}")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise PointsError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None  # one line
    return parse_points(doc)


def check_inside(cfg: PointsConfig, width: int, height: int) -> None:
    """Raise if a point's template does not lie inside a width x height image."""
    for p in cfg.points:
        if not (p.width_px / 2 <= p.x + 0.5 <= width - p.width_px / 2 and p.height_px / 2 <= p.y + 0.5 <= height - p.height_px / 2):
            raise PointsError(f"point {p.id} at ({p.x:.1f}, {p.y:.1f}) with size {p.width_px}x{p.height_px} is outside the {width}x{height} image")


def dump_points(cfg: PointsConfig) -> str:
    doc: dict = {"measure_axis": cfg.measure_axis}
    if cfg.reference_length_mm is not None:
        doc["reference_length_mm"] = cfg.reference_length_mm
    if cfg.mm_per_px is not None:
        doc["mm_per_px"] = cfg.mm_per_px
    doc["points"] = [
        {"id": p.id, "role": p.role, "x": round(p.x, 4), "y": round(p.y, 4),
         "size": p.width_px if p.width_px == p.height_px else [p.width_px, p.height_px]}
        for p in cfg.points
    ]
    return yaml.safe_dump(doc, sort_keys=False)


@dataclass(frozen=True)
class PointsChange:
    """A change of the points at run time: the whole new set, from which stamp, which points were moved.

    A moved point keeps its id and restarts where it was put; every other point that was
    there already carries on from where the tracker has it.
    """

    points: PointsConfig
    from_stamp_ns: int
    moved: tuple[str, ...] = ()


def change_text(points: PointsConfig, from_stamp_ns: int, moved: tuple[str, ...] = ()) -> str:
    """The message text of a change: points.yaml plus ``from_stamp_ns`` (and ``moved``, the ids moved)."""
    text = dump_points(points) + f"from_stamp_ns: {int(from_stamp_ns)}\n"
    return text + yaml.safe_dump({"moved": list(moved)}, default_flow_style=None) if moved else text


def parse_change(text: str) -> PointsChange:
    """The change a message says; InputError when it is not one (or moves a point it does not have)."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"points change: not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("from_stamp_ns"), int) or isinstance(doc["from_stamp_ns"], bool):
        raise InputError("points change: an integer from_stamp_ns is needed")
    points = parse_points(doc)
    moved = doc.get("moved", [])
    if not isinstance(moved, list) or not all(isinstance(m, str) and m in points.ids for m in moved):
        raise InputError(f"points change: moved must list ids of the points, not {moved!r}")
    return PointsChange(points, doc["from_stamp_ns"], tuple(moved))


POINTS_TOPIC = "/bladevib/points"  # the changes asked for (the console's clicks)
APPLIED_TOPIC = "/bladevib/points_applied"  # the changes as the tracker took them


def recorded_changes(bag_dir: str | Path, topic: str = POINTS_TOPIC) -> list[PointsChange]:
    """The points changes a bag recorded (interfaces §9), by ``from_stamp_ns``; [] if none.

    The graph's tracker publishes each change it took on ``/bladevib/points_applied``, stamped
    with the image it took it at (a click that reached it late is taken at its next image, not
    at the stamp the console asked for): when the bag has that topic, those are the changes,
    else the requests on ``topic``. A message that is not a change is an InputError naming
    the bag: a replay that left it out would not give the live numbers.
    """
    from bladevib_ros.io.bag import SessionBag  # rosbags: imported only when a bag is read

    changes = []
    with SessionBag(bag_dir) as bag:
        topic = APPLIED_TOPIC if APPLIED_TOPIC in bag.topics else topic
        if topic not in bag.topics:
            return []
        for _, _, raw, conn in bag.messages([topic]):
            try:
                changes.append(parse_change(bag.deserialize(raw, conn.msgtype).data))
            except InputError as exc:
                raise PointsError(f"{bag_dir}: {topic}: {exc}") from None
    return sorted(changes, key=lambda c: c.from_stamp_ns)
