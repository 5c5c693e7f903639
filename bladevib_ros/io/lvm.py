"""LabVIEW measurement files (.lvm, text): the channels of the data block, decimal comma or point.

Layout (LabVIEW "Write To Measurement File"): a file header and a segment header,
each closed by a line starting ``***End_of_Header***``; the segment header holds
``Delta_X`` (the sample interval) and ``Decimal_Separator``; then one line of
column names (``X_Value``, channel names, ``Comment``) and tab-separated rows.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bladevib_ros.errors import InputError


class LvmError(InputError):
    """A .lvm file that cannot be read."""


@dataclass
class Lvm:
    dt_s: float
    columns: list[str]
    values: np.ndarray  # [n, len(columns)]


def read_lvm(path: str | Path) -> Lvm:
    path = Path(path)
    if not path.is_file():
        raise LvmError(f"file not found: {path}")
    lines = path.read_text(encoding="latin-1").splitlines()
    ends = [i for i, ln in enumerate(lines) if ln.startswith("***End_of_Header***")]
    if len(ends) < 2:
        raise LvmError(f"{path}: not a LabVIEW .lvm file (needs a file and a segment header)")
    head = {ln.split("\t")[0]: ln.split("\t")[1:] for ln in lines[:ends[1]] if "\t" in ln}
    comma = (head.get("Decimal_Separator") or ["."])[0] == ","
    names = lines[ends[1] + 1].split("\t")
    keep = [j for j, c in enumerate(names) if c and c not in ("X_Value", "Comment")]

    def num(text: str) -> float:
        return float(text.replace(",", ".") if comma else text)

    try:
        dt = num(head["Delta_X"][0])
        rows = [[num(ln.split("\t")[j]) for j in keep] for ln in lines[ends[1] + 2:] if ln.strip()]
    except (KeyError, IndexError, ValueError) as exc:
        raise LvmError(f"{path}: unreadable data block ({exc})") from None
    return Lvm(dt, [names[j] for j in keep], np.array(rows, float).reshape(-1, len(keep)))
