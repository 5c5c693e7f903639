"""Real tracking sequences with ground-truth boxes (``../shared/data/tracking_dev``), OTB protocol.

The first frame's box becomes the point (its centre, its size); a tracker's box in a later frame is its
point's position with the first box's size times its scale. Success: the fraction of frames whose
overlap (IoU) with the truth exceeds a threshold, averaged over 21 thresholds 0, 0.05, ..., 1 (the area
under the success curve, Wu, Lim & Yang, CVPR 2013); precision@20: the fraction with the centre within
20 px of the truth's. A frame where the tracker reports no valid point counts as a failure (overlap 0,
centre error infinite), as an empty cell in ``bladevib track``'s CSV.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.io.points import parse_points

SEQUENCES = Path(__file__).resolve().parents[3] / "shared" / "data" / "tracking_dev"
NAMES = ("Drone1", "MotorcycleChase", "jogging")
THRESHOLDS = np.linspace(0.0, 1.0, 21)


@dataclass(frozen=True)
class Sequence:
    name: str
    files: list[Path]
    truth_xywh: np.ndarray  # [T, 4] OTB boxes, 1-based top-left corner + size


@dataclass(frozen=True)
class Score:
    auc: float
    precision_20px: float
    valid_fraction: float
    updates_per_s: float  # 1 / (CPU seconds per frame update), one point


def load_sequence(folder: Path) -> Sequence:
    root = folder / "img" if (folder / "img").is_dir() else folder
    files = sorted((p for p in root.iterdir() if p.suffix.lower() in (".jpg", ".png")),
                   key=lambda p: int(re.findall(r"\d+", p.stem)[-1]))
    truth = np.loadtxt(folder / "groundtruth_xywh.txt", delimiter=",", ndmin=2)
    return Sequence(folder.name, files[: len(truth)], truth[: len(files)])


def available() -> list[Sequence]:
    return [load_sequence(SEQUENCES / n) for n in NAMES if (SEQUENCES / n / "groundtruth_xywh.txt").is_file()]


def points_yaml(box_xywh: np.ndarray) -> dict:
    """points.yaml content for one OTB box: its centre in 0-based pixel coordinates, its size."""
    x, y, w, h = (float(v) for v in box_xywh)
    return {"points": [{"id": "P1", "x": x - 1 + (w - 1) / 2, "y": y - 1 + (h - 1) / 2,
                        "size": [max(4, int(round(w))), max(4, int(round(h)))]}]}


def boxes_from_track(x: np.ndarray, y: np.ndarray, scale: np.ndarray, first_box: np.ndarray) -> np.ndarray:
    """OTB boxes [T, 4] from 0-based centres and scales (NaN rows where nothing was reported)."""
    w, h = first_box[2] * scale, first_box[3] * scale
    return np.stack([x + 1 - (w - 1) / 2, y + 1 - (h - 1) / 2, w, h], axis=1)


def overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes [T, 4] (x, y, w, h); 0 where a box is NaN."""
    x0, y0 = np.maximum(a[:, 0], b[:, 0]), np.maximum(a[:, 1], b[:, 1])
    x1 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    y1 = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    iou = inter / (a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter)
    return np.nan_to_num(iou, nan=0.0)


def success_auc(pred: np.ndarray, truth: np.ndarray) -> float:
    iou = overlap(pred, truth)
    return float(np.mean([(iou > t).mean() for t in THRESHOLDS]))


def precision_20px(pred: np.ndarray, truth: np.ndarray) -> float:
    d = np.hypot(*((pred[:, :2] + pred[:, 2:] / 2) - (truth[:, :2] + truth[:, 2:] / 2)).T)
    return float(np.mean(np.nan_to_num(d, nan=np.inf) <= 20.0))


def grey_frames(seq: Sequence) -> list[np.ndarray]:
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in seq.files]


def run_ours(seq: Sequence, frames: list[np.ndarray], params=None) -> Score:
    """Our tracker on a sequence as ``bladevib track`` runs it (frame 0 initialises, not scored)."""
    from bladevib_ros.core.tracker import MultiPointTracker

    tracker = MultiPointTracker(parse_points(points_yaml(seq.truth_xywh[0])), params)
    rows, cpu = [], 0.0
    for k, img in enumerate(frames):
        t0 = time.thread_time()
        f = tracker.update(img, k)
        cpu += time.thread_time() - t0 if k else 0.0
        ok = bool(f.valid[0])
        rows.append((f.x[0], f.y[0], f.scale[0]) if ok else (np.nan, np.nan, np.nan))
    xys = np.array(rows)
    pred = boxes_from_track(xys[:, 0], xys[:, 1], xys[:, 2], seq.truth_xywh[0])
    return _score(pred, seq.truth_xywh, cpu, len(frames))


def run_opencv(kind: str, seq: Sequence, frames: list[np.ndarray]) -> Score:
    """OpenCV's CSRT or KCF (opencv-contrib) on the colour frames, initialised with the first box."""
    make = getattr(cv2, f"Tracker{kind}_create", None) or getattr(cv2.legacy, f"Tracker{kind}_create")
    tr = make()
    colour = [cv2.imread(str(p)) for p in seq.files]
    x, y, w, h = seq.truth_xywh[0]
    tr.init(colour[0], (int(x - 1), int(y - 1), int(w), int(h)))
    pred, cpu = [seq.truth_xywh[0]], 0.0
    for img in colour[1:]:
        t0 = time.thread_time()
        ok, b = tr.update(img)
        cpu += time.thread_time() - t0
        pred.append(np.array([b[0] + 1, b[1] + 1, b[2], b[3]], float) if ok else np.full(4, np.nan))
    return _score(np.array(pred), seq.truth_xywh, cpu, len(frames))


def _score(pred: np.ndarray, truth: np.ndarray, cpu_s: float, n: int) -> Score:
    pred, truth = pred[1:], truth[1:]
    return Score(success_auc(pred, truth), precision_20px(pred, truth), float(np.isfinite(pred[:, 0]).mean()),
                 (n - 1) / cpu_s if cpu_s > 0 else float("inf"))


def section(with_opencv: bool) -> str:
    """The markdown table: ours (and CSRT/KCF when opencv-contrib is there) on every available sequence."""
    seqs = available()
    if not seqs:
        return f"## Real tracking sequences\n\nNot run: {SEQUENCES} is absent.\n"
    kinds = [k for k in ("CSRT", "KCF") if with_opencv and hasattr(cv2, f"Tracker{k}_create")]
    results: dict[str, list[Score]] = {"ours": []}
    for k in kinds:
        results[k] = []
    for seq in seqs:
        frames = grey_frames(seq)
        results["ours"].append(run_ours(seq, frames))
        for k in kinds:
            results[k].append(run_opencv(k, seq, frames))
    head = "| method | " + " | ".join(f"{s.name} AUC / P@20 / valid" for s in seqs) + " | mean AUC | mean P@20 | updates/s (median) |"
    rows = [head, "|" + "---|" * (len(seqs) + 4)]
    for name, scores in results.items():
        cells = [f"{s.auc:.3f} / {s.precision_20px:.2f} / {s.valid_fraction:.2f}" for s in scores]
        rows.append(f"| {name} | " + " | ".join(cells) + f" | {np.mean([s.auc for s in scores]):.3f} | "
                    f"{np.mean([s.precision_20px for s in scores]):.3f} | "
                    f"{np.median([s.updates_per_s for s in scores]):.0f} |")
    missing = "" if kinds else " CSRT/KCF not in this OpenCV build (run through scripts/bench.sh)."
    return ("## Real tracking sequences (`tracking_dev`, OTB protocol)\n\n"
            "First-frame box as the point; success AUC over 21 IoU thresholds 0..1, precision@20 px, fraction "
            "of frames reported valid (an invalid frame scores as a failure). Updates/s: 1 / CPU time per frame "
            "of the tracker, one thread, decoding excluded." + missing + "\n\n" + "\n".join(rows) + "\n")


if __name__ == "__main__":
    print(section(True))
