"""``bladevib fleet add | analyze | report``: a catalogue of inspections (interfaces §6).

Dask is imported by ``fleet analyze`` only.
"""
from __future__ import annotations

import datetime as dt
import math
import sys
from pathlib import Path

from bladevib_ros.errors import InputError


def configure(parser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    add = sub.add_parser("add", help="add bag directories as inspections of one blade")
    add.add_argument("bags", nargs="+", type=Path, metavar="BAG_DIR")
    add.add_argument("--turbine", required=True, help="turbine id")
    add.add_argument("--blade", required=True, help="blade id (A, B, C or 1, 2, 3)")
    add.add_argument("--date", help="inspection date YYYY-MM-DD (default: the bag's first message, UTC)")
    add.add_argument("--site", default="default", help="wind farm of the turbine (default: default)")
    add.add_argument("--drone", help="drone used (free text)")
    add.add_argument("--camera", help="camera used (free text)")
    add.add_argument("--temperature-c", type=float, metavar="DEG_C",
                     help="air temperature during the flight (°C); alarms correct frequencies for it")
    add.add_argument("--blade-azimuth-deg", type=float, metavar="DEG",
                     help="the parked blade's azimuth (0 = pointing up, 180 = down); alarms correct for it")
    analyze = sub.add_parser("analyze", help="analyse every inspection not yet analysed with this version, on Dask")
    analyze.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                         help="Dask scheduler of a cluster (default: a local cluster on this machine)")
    analyze.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    analyze.add_argument("--results", type=Path,
                         help="folder of the per-inspection outputs (default: fleet_results/ beside an SQLite "
                              "catalogue, else in the working folder); on a cluster it must be on storage every "
                              "worker sees")
    analyze.add_argument("--params", help="ROS 2 parameter file of the graph (default: config/graph.yaml)")
    analyze.add_argument("--retry-failed", action="store_true", help="analyse again the inspections that failed")
    report = sub.add_parser("report", help="write fleet.html and fleet.json")
    report.add_argument("--out", type=Path, default=Path("."), help="output folder (default: the working folder)")
    from bladevib_ros.fleet.catalogue import DEFAULT_DB

    for p in (add, analyze, report):
        p.add_argument("--db", default=DEFAULT_DB, metavar="PATH|URL",
                       help=f"catalogue: an SQLite file (default: ./{DEFAULT_DB}) or an SQLAlchemy URL such as "
                            "postgresql://USER@HOST/DB")


def _existing(db: str):
    from bladevib_ros.fleet.catalogue import Catalogue

    return Catalogue(db, create=False)


def _add(args) -> int:
    from bladevib_ros.fleet.catalogue import Catalogue, bag_date
    from bladevib_ros.io.bag import check_bag_dir

    if args.date is not None:
        try:
            dt.date.fromisoformat(args.date)
        except ValueError:
            raise InputError(f"--date {args.date}: not a date YYYY-MM-DD") from None
    if args.temperature_c is not None and not -60.0 <= args.temperature_c <= 60.0:
        raise InputError(f"--temperature-c {args.temperature_c:g}: not an air temperature (-60 to 60 °C)")
    if args.blade_azimuth_deg is not None and not math.isfinite(args.blade_azimuth_deg):
        raise InputError("--blade-azimuth-deg: give a finite angle in degrees")
    for name, value in (("--turbine", args.turbine), ("--blade", args.blade)):
        if not value.strip() or "/" in value:
            raise InputError(f"{name} {value!r}: give a non-empty name without '/'")
    bags = [check_bag_dir(b) for b in args.bags]  # every bag checked before any is added
    with Catalogue(args.db) as cat:
        for bag in bags:
            date = args.date or bag_date(bag)
            ins_id, new = cat.add_inspection(bag, args.turbine, args.blade, date, args.site, args.drone, args.camera,
                                             temperature_c=args.temperature_c,
                                             blade_azimuth_deg=args.blade_azimuth_deg)
            state = "added" if new else "already in the catalogue"
            print(f"fleet add: {args.turbine}/{args.blade} {date} {bag}: {state} (inspection {ins_id})")
    return 0


def _analyze(args) -> int:
    from bladevib_ros import __version__
    from bladevib_ros.fleet.runner import open_client, run_batch

    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise InputError(f"--scheduler {args.scheduler}: give an address such as tcp://HOST:8786")
    with _existing(args.db) as cat:
        results = args.results or cat.folder / "fleet_results"
        pending = len(cat.pending(__version__, args.retry_failed))
        if not pending:
            print(f"fleet analyze: nothing to do, every inspection has a result of version {__version__}")
            return 0
        bar = _progress_bar(pending)
        done = [0]

        def on_result(ins, outcome, n, total):
            done[0] = n
            text = outcome["error"] or ", ".join(f"{m['frequency_hz']:.3f}" for m in outcome["modal"]["modes"]) + " Hz"
            line = f"fleet analyze: [{n}/{total}] {ins.turbine}/{ins.blade} {ins.date}: {text}"
            if bar is None:
                print(line, flush=True)
            else:
                bar.write(line, file=sys.stderr)
                bar.update(1)

        client = open_client(args.scheduler, args.workers)
        try:
            summary = run_batch(cat, __version__, Path(results), client, args.params, args.retry_failed, on_result)
        except KeyboardInterrupt:
            print(f"fleet analyze: interrupted: {done[0]} of {pending} stored; run it again to resume",
                  file=sys.stderr)
            return 130
        finally:
            if bar is not None:
                bar.close()
            _close(client)
    print(f"fleet analyze: {summary.stored - len(summary.failed)} inspections analysed with version {__version__}, "
          f"{len(summary.failed)} failed; outputs in {results}")
    if summary.failed:  # bad bags: stored as failed (fleet report lists them), retried with --retry-failed
        print(f"bladevib fleet: error: {len(summary.failed)} of {summary.total} inspections failed, first: "
              f"{summary.failed[0][0].bag}: {summary.failed[0][1]}", file=sys.stderr)
        return 2
    return 0


def _progress_bar(total: int):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="inspection", desc="fleet analyze", file=sys.stderr)


def _close(client) -> None:
    cluster = client.cluster  # None on a remote scheduler: its cluster is not ours to stop
    client.close()
    if cluster is not None:
        cluster.close()


def _report(args) -> int:
    from bladevib_ros.fleet.html import write_fleet_html
    from bladevib_ros.fleet.report import fleet_document
    from bladevib_ros.io.modal_json import to_json
    from bladevib_ros.io.outputs import OutputDir

    out = OutputDir(args.out, ("fleet.html", "fleet.json"))
    with _existing(args.db) as cat:
        doc = fleet_document(cat.report_rows(), out.path.resolve())
    out.write_text("fleet.json", to_json(doc) + "\n")
    out.write("fleet.html", lambda p: write_fleet_html(doc, p))
    s = doc["summary"]
    print(f"fleet report: {s['turbines']} turbines, {s['blades']} blades, {s['inspections']} inspections "
          f"({s['analysed']} analysed, {s['failed']} failed); {s['alarms']} alarms")
    for a in doc["alarms"]:
        raw = (f"; corrected for {', '.join(a['corrected_for'])}, as measured {a['raw']['change_pct']:+.2f} % "
               f"({a['raw']['sigma']:+.1f} σ)") if "raw" in a else ""
        print(f"fleet report: ALARM {a['kind']} {a['turbine']}/{a['blade']} mode {a['mode']}: "
              f"{a['change_pct']:+.2f} % ({a['sigma']:+.1f} σ) on {a['date']} against {a['reference']}{raw}")
    print("fleet report: wrote " + ", ".join(str(p) for p in out.written))
    return 0


def run(args) -> int:
    return {"add": _add, "analyze": _analyze, "report": _report}[args.action](args)
