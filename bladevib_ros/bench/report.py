"""What report.html costs within ``bladevib analyze``: its CPU against the analysis's, in one process.

Per session a fresh interpreter runs ``pipeline.analyze_bag`` (its decoder
process included through ``RUSAGE_CHILDREN``), then imports the report module
and writes report.html; the share is report CPU / (analysis + report) CPU of one
process, so the machine's load cancels out. Sessions: ``bags/demo`` and, with
../shared beside the repository, ``dev_hardmount_ambient``.

    python -m bladevib_ros.bench.report [--quick]   # --quick: bags/demo only; writes docs/bench/report.md
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from bladevib_ros.bench.machine import fmt

ROOT = Path(__file__).resolve().parents[2]
SESSIONS = {"bags/demo": ROOT / "bags" / "demo",
            "dev_hardmount_ambient": ROOT.parent / "shared" / "data" / "dev_sessions" / "dev_hardmount_ambient"}
REPEATS = {True: 1, False: 3}

_CHILD = """
import json, resource, sys, tempfile, time
from pathlib import Path
from bladevib_ros.pipeline import analyze_bag

def cpu():
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

c0 = cpu()
res = analyze_bag(sys.argv[1])
c1 = cpu()
from bladevib_ros.report.html import write_report
with tempfile.TemporaryDirectory() as tmp:
    write_report(res, Path(tmp) / "report.html")
    size = (Path(tmp) / "report.html").stat().st_size
c2 = cpu()
print(json.dumps({"analysis_s": c1 - c0, "report_s": c2 - c1, "bytes": size, "frames": len(res.t_s)}))
"""


def measure(bag: Path) -> dict:
    """CPU seconds of the analysis and of the report, in one fresh process."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(bag)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> str:
    import numpy as np

    from bladevib_ros.report.svgplot import MARGIN_PX, WIDTH_PX

    columns = WIDTH_PX - MARGIN_PX["left"] - MARGIN_PX["right"]
    rows = ["| session | frames | analysis CPU [s] | report CPU [s] | report share [%] | report.html [kB] |",
            "|---|---|---|---|---|---|"]
    for name, bag in SESSIONS.items():
        if not bag.is_dir() or (quick and name != "bags/demo"):
            continue
        runs = [measure(bag) for _ in range(REPEATS[quick])]
        share = [100 * r["report_s"] / (r["analysis_s"] + r["report_s"]) for r in runs]
        med = lambda key: float(np.median([r[key] for r in runs]))  # noqa: E731
        rows.append(f"| {name} | {runs[0]['frames']} | {fmt(med('analysis_s'), 2)} | {fmt(med('report_s'), 3)} | "
                    f"{fmt(float(np.median(share)), 2)} | {runs[0]['bytes'] / 1e3:.0f} |")
    return ("## report.html within `bladevib analyze` (`bench/report.py`)\n\n"
            f"Medians of {REPEATS[quick]} fresh processes per session; CPU = user + system of the process and its "
            "decoder process; the report's CPU includes importing its module. Plots are inline SVG, each trace "
            f"min/max-decimated to the plot's {columns} pixel columns.\n\n" + "\n".join(rows) + "\n")


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("report", "report.html's cost within bladevib analyze", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
