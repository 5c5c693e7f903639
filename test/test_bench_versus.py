"""bench/versus: an earlier commit's tracker against this checkout's, interleaved in one process."""
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.bench import versus

ROOT = Path(__file__).resolve().parents[1]


def _committed_head_matches_worktree() -> bool:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        return False
    diff = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--", "bladevib_ros"])
    return diff.returncode == 0


@pytest.mark.skipif(not _committed_head_matches_worktree(), reason="needs a git checkout whose bladevib_ros is HEAD's")
def test_head_against_itself_gives_the_same_positions(capsys):
    assert versus.main(["HEAD", "--sessions", "synthetic7", "--frames", "5"]) == 0
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| synthetic7 |")]
    cells = [c.strip() for c in row[0].strip("|").split("|")]
    assert cells[1] == "5" and float(cells[-1]) == 0.0  # the same code: bit-identical tracks
    assert 0.2 < float(cells[4]) < 5.0  # a ratio of CPU times (no speed claim at 5 frames)


def test_exported_package_imports_itself_only(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout")
    versus.export_package("HEAD", tmp_path)
    sources = [p.read_text() for p in (tmp_path / versus.THEN).rglob("*.py")]
    assert sources and not any("bladevib_ros" in s for s in sources)


def test_unknown_commit_is_a_one_line_error(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout")
    with pytest.raises(SystemExit, match="no package at 'no-such-commit'"):
        versus.export_package("no-such-commit", tmp_path)
    assert not any(tmp_path.iterdir())  # nothing half-exported


def test_block_ratio_compares_the_same_frames_of_a_tracker_that_skips_its_filter():
    """Then: 4 ms every frame; now: 4 ms every 4th frame, 1 ms between (mean 1.75 ms); the machine twice as slow
    in the second half. The per-frame median would say 0.25."""
    then = np.full(64, 4e-3)
    now = np.where(np.arange(64) % 4 == 0, 4e-3, 1e-3)
    slow = np.where(np.arange(64) < 32, 1.0, 2.0)
    cpu = np.stack([then * slow, now * slow], axis=1)
    assert versus.block_ratio(cpu) == pytest.approx(1.75 / 4)
    assert versus.block_ratio(cpu[:5]) == pytest.approx(cpu[:5, 1].sum() / cpu[:5, 0].sum())
