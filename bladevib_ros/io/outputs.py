"""An output folder written atomically, with the files of an earlier run that this one does not write removed."""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path


class OutputDir:
    """Files of one run in ``path``: each written to a temporary name and renamed into place.

    A reader (a browser on report.html, a script polling modal.json) never sees
    half a file, and an interrupted run leaves the previous file intact.
    :meth:`remove_stale` deletes the files among ``known`` (the names this
    command ever writes) that this run did not write: a metrics.json of an
    earlier synthetic session beside the results of a real flight would be read
    as theirs. Files of other names are never touched.
    """

    def __init__(self, path: str | Path, known: Iterable[str]):
        self.path = Path(path)
        self.known = set(known)
        self.written: list[Path] = []
        if self.path.exists() and not self.path.is_dir():
            raise NotADirectoryError(20, "output path exists and is not a folder", str(self.path))
        self.path.mkdir(parents=True, exist_ok=True)

    def write(self, name: str, writer: Callable[[Path], object]) -> Path:
        """``writer(tmp_path)`` writes the file; it then replaces ``path/name`` in one rename."""
        final = self.path / name
        tmp = self.path / f".{name}.{os.getpid()}.tmp"
        try:
            writer(tmp)
            os.replace(tmp, final)
        finally:
            tmp.unlink(missing_ok=True)
        self.written.append(final)
        return final

    def write_text(self, name: str, text: str) -> Path:
        return self.write(name, lambda p: p.write_text(text))

    def remove_stale(self) -> list[Path]:
        stale = [self.path / n for n in sorted(self.known) if self.path / n not in self.written and (self.path / n).is_file()]
        for p in stale:
            p.unlink()
        return stale
