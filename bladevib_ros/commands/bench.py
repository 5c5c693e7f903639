"""``bladevib bench``: regenerate every benchmark and write docs/benchmarks.md."""
from __future__ import annotations

import importlib
import time
from pathlib import Path

from bladevib_ros.bench.machine import page
from bladevib_ros.errors import InputError

DOCS = Path("docs")  # relative to where it runs: the repository root

AREAS = ["undistort", "tracking", "drift", "modal", "pipeline", "budget", "table1", "graph", "live", "sim", "telemetry",
         "points", "fleet", "offline", "modal_replicas", "report"]


def configure(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="small sessions and fewer repetitions (a few minutes)")
    parser.add_argument("--only", default="", help=f"comma-separated subset of: {', '.join(AREAS)}")
    parser.add_argument("--out", default=None, help="markdown file of all the areas run (default: docs/benchmarks.md; "
                        "with --only, each area's own page docs/bench/AREA.md instead)")


def run(args) -> int:
    areas = [a.strip() for a in args.only.split(",") if a.strip()] or AREAS
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        raise InputError(f"unknown benchmark area {', '.join(unknown)} (choose from {', '.join(AREAS)})")
    own_pages = bool(args.only) and args.out is None  # a subset must not replace the page of all areas
    sections = []
    for area in areas:
        module = importlib.import_module(f"bladevib_ros.bench.{area}")
        t0 = time.perf_counter()
        print(f"bench: {area} ...", flush=True)
        section = module.run(quick=args.quick)
        print(f"bench: {area} done in {time.perf_counter() - t0:.0f} s", flush=True)
        sections.append(section)
        if getattr(module, "WRITES_PAGE", False) or own_pages:  # as ``python -m bladevib_ros.bench.<area>``
            own = (Path(args.out).parent if args.out else DOCS) / "bench" / f"{area}.md"
            own.parent.mkdir(parents=True, exist_ok=True)
            own.write_text(page(module.__doc__.split("\n")[0], f"bladevib bench --only {area}"
                                + (" --quick" if args.quick else ""), section))
    if own_pages:
        return 0
    command = "bladevib bench" + (" --quick" if args.quick else "") + (f" --only {args.only}" if args.only else "")
    out = Path(args.out) if args.out else DOCS / "benchmarks.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page("bladevib_ros benchmarks", command, "\n\n".join(sections)))
    print(f"bench: wrote {out}")
    return 0
