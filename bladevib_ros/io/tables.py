"""CSV tables of the interfaces: displacement.csv / ground_truth.csv, track CSVs, signal CSVs."""
from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bladevib_ros.errors import InputError


class TableError(InputError):
    """A CSV that does not have the layout the interfaces define."""


@dataclass
class Table:
    """Columns of a ``t,<channel>,...`` CSV; empty cells are NaN."""

    t_s: np.ndarray
    columns: list[str]
    values: np.ndarray  # [n, len(columns)]

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


def read_table(path: str | Path) -> Table:
    path = Path(path)
    if not path.is_file():
        raise TableError(f"file not found: {path}")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or not rows[0] or rows[0][0].strip() != "t":
        raise TableError(f"{path}: the header must start with 't' (got {rows[0][:3] if rows else 'an empty file'})")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise TableError(f"{path}: duplicate column names in the header")
    data = np.full((len(rows) - 1, len(header)), np.nan)
    for i, row in enumerate(rows[1:]):
        if len(row) > len(header):
            raise TableError(f"{path}: row {i + 2} has {len(row)} cells, the header {len(header)}")
        for j, cell in enumerate(row):
            cell = cell.strip()
            if cell:
                try:
                    data[i, j] = float(cell)
                except ValueError:
                    raise TableError(f"{path}: row {i + 2}, column {header[j]!r}: not a number: {cell!r}") from None
    if data.shape[0] and not np.all(np.isfinite(data[:, 0])):
        raise TableError(f"{path}: every row needs a time t")
    return Table(data[:, 0], header[1:], data[:, 1:])


def write_table(path: str | Path, t_s: Sequence[float], columns: Sequence[str], values: np.ndarray, digits: int = 6) -> None:
    """Write ``t,<columns>``; NaN becomes an empty cell (a point not tracked in that frame)."""
    values = np.asarray(values, float)
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", *columns])
        for t, row in zip(t_s, values):
            w.writerow([f"{t:.9f}", *("" if not np.isfinite(v) else f"{v:.{digits}f}" for v in row)])
