"""The machine a benchmark ran on, for the header of every results page."""
from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone


def fmt(value: float | None, digits: int) -> str:
    """A figure of a results table with ``digits`` decimals; "–" where there is none (None, NaN, inf)."""
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _git_rev() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(__file__), timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def describe() -> str:
    import cv2
    import numpy
    import scipy

    return (f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, commit {_git_rev()}, {_cpu_model()}, "
            f"{os.cpu_count()} cores, Python {sys.version.split()[0]}, numpy {numpy.__version__}, "
            f"scipy {scipy.__version__}, OpenCV {cv2.__version__}, {platform.system()} {platform.release()}")


def page(title: str, command: str, body: str) -> str:
    return f"# {title}\n\nMade by `{command}` on {describe()}.\n\n{body.rstrip()}\n"


def standalone(area: str, title: str, run, argv: list[str] | None = None) -> int:
    """``python -m bladevib_ros.bench.<area> [--quick]``: run one benchmark, write docs/bench/<area>.md."""
    import argparse
    from pathlib import Path

    ap = argparse.ArgumentParser(description=title)
    ap.add_argument("--quick", action="store_true", help="smaller sessions, fewer repetitions")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[2] / "docs" / "bench" / f"{area}.md")
    args = ap.parse_args(argv)
    command = f"python -m bladevib_ros.bench.{area}" + (" --quick" if args.quick else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page(title, command, run(args.quick)))
    print(f"wrote {args.out}")
    return 0
