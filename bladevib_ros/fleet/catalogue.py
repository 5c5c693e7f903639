"""The fleet catalogue: sites, turbines, blades, inspections and their results in SQLite.

The stdlib ``sqlite3`` is enough for one file per inspection company (a
10 000-inspection catalogue is a few MB and answers the report's query in
milliseconds) and adds no dependency. The schema evolves by numbered
migrations recorded in ``PRAGMA user_version``: opening an older file brings it
up to date in one transaction. Results are kept per software version, so
re-analysing with a newer release keeps the old numbers beside the new.
"""
from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from bladevib_ros.errors import InputError

DEFAULT_DB = "fleet.sqlite"

MIGRATIONS = (
    """
    CREATE TABLE sites (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE);
    CREATE TABLE turbines (id INTEGER PRIMARY KEY, site_id INTEGER NOT NULL REFERENCES sites(id),
                           name TEXT NOT NULL UNIQUE);
    CREATE TABLE blades (id INTEGER PRIMARY KEY, turbine_id INTEGER NOT NULL REFERENCES turbines(id),
                         name TEXT NOT NULL, UNIQUE (turbine_id, name));
    CREATE TABLE inspections (id INTEGER PRIMARY KEY, blade_id INTEGER NOT NULL REFERENCES blades(id),
                              bag TEXT NOT NULL, content_sha256 TEXT NOT NULL, date TEXT NOT NULL,
                              drone TEXT, camera TEXT, points_yaml TEXT, added_unix_s REAL NOT NULL,
                              UNIQUE (blade_id, content_sha256));
    CREATE TABLE results (id INTEGER PRIMARY KEY, inspection_id INTEGER NOT NULL REFERENCES inspections(id),
                          version TEXT NOT NULL, status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
                          error TEXT, out_dir TEXT, analysed_unix_s REAL NOT NULL, elapsed_s REAL,
                          worker TEXT, modal_json TEXT, run_json TEXT, telemetry_used INTEGER,
                          UNIQUE (inspection_id, version));
    CREATE TABLE modes (result_id INTEGER NOT NULL REFERENCES results(id) ON DELETE CASCADE,
                        number INTEGER NOT NULL, frequency_hz REAL NOT NULL, frequency_std_hz REAL,
                        damping_ratio REAL, damping_std REAL, flags TEXT NOT NULL,
                        PRIMARY KEY (result_id, number));
    CREATE INDEX inspections_blade ON inspections (blade_id, date);
    """,
)


@dataclass(frozen=True)
class Inspection:
    id: int
    turbine: str
    blade: str
    date: str
    bag: str


def bag_sha256(bag_dir: Path) -> str:
    """Content hash of a bag directory: every regular file's name and bytes, in name order."""
    h = hashlib.sha256()
    for path in sorted(p for p in bag_dir.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(bag_dir)).encode() + b"\0")
        with path.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()


def bag_date(bag_dir: Path) -> str:
    """YYYY-MM-DD (UTC) of the bag's first message from metadata.yaml."""
    import yaml

    try:
        info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        ns = int(info["starting_time"]["nanoseconds_since_epoch"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        raise InputError(f"{bag_dir}: no date in metadata.yaml ({type(exc).__name__}); give --date") from None
    return time.strftime("%Y-%m-%d", time.gmtime(ns / 1e9))


class Catalogue:
    """An open catalogue file; every public method is one transaction."""

    def __init__(self, path: str | Path):
        text = str(path)
        if "://" in text and not text.startswith("sqlite:///"):
            raise InputError(f"--db {text}: only SQLite catalogues (a file, or sqlite:///PATH) are supported")
        self.path = Path(text.removeprefix("sqlite:///"))
        if self.path.is_dir():
            raise InputError(f"--db {self.path} is a folder, not a catalogue file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=30.0)
        try:
            self.db.execute("PRAGMA foreign_keys = ON")
            self.db.execute("PRAGMA journal_mode = WAL")  # a report may read while analyze writes
            self._migrate()
        except sqlite3.DatabaseError as exc:
            self.db.close()
            raise InputError(f"{self.path}: not a fleet catalogue ({exc})") from None
        except InputError:
            self.db.close()
            raise

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Catalogue:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def schema_version(self) -> int:
        return int(self.db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        version = self.schema_version
        if version > len(MIGRATIONS):
            raise InputError(f"{self.path}: catalogue schema {version} is newer than this bladevib "
                             f"({len(MIGRATIONS)}); upgrade bladevib")
        for number in range(version, len(MIGRATIONS)):
            # executescript commits first; BEGIN..COMMIT makes each step all or nothing
            self.db.executescript(f"BEGIN; {MIGRATIONS[number]}; PRAGMA user_version = {number + 1}; COMMIT;")

    # -- adding ---------------------------------------------------------------
    def _id(self, table: str, where: dict, insert: dict | None = None) -> int:
        cond = " AND ".join(f"{k} = ?" for k in where)
        row = self.db.execute(f"SELECT id FROM {table} WHERE {cond}", tuple(where.values())).fetchone()
        if row:
            return int(row[0])
        values = {**where, **(insert or {})}
        cur = self.db.execute(f"INSERT INTO {table} ({', '.join(values)}) VALUES ({', '.join('?' * len(values))})",
                              tuple(values.values()))
        return int(cur.lastrowid)

    def add_inspection(self, bag: Path, turbine: str, blade: str, date: str, site: str = "default",
                       drone: str | None = None, camera: str | None = None, sha256: str | None = None) -> tuple[int, bool]:
        """(inspection id, True when new); the same bag content for the same blade is added once."""
        points = bag / "points.yaml"
        sha = sha256 or bag_sha256(bag)
        with self.db:
            site_id = self._id("sites", {"name": site})
            row = self.db.execute("SELECT t.id, s.name FROM turbines t JOIN sites s ON s.id = t.site_id "
                                  "WHERE t.name = ?", (turbine,)).fetchone()
            if row and row[1] != site:
                raise InputError(f"turbine {turbine} is already at site {row[1]}, not {site}")
            turbine_id = int(row[0]) if row else self._id("turbines", {"name": turbine}, {"site_id": site_id})
            blade_id = self._id("blades", {"turbine_id": turbine_id, "name": blade})
            row = self.db.execute("SELECT id FROM inspections WHERE blade_id = ? AND content_sha256 = ?",
                                  (blade_id, sha)).fetchone()
            if row:
                return int(row[0]), False
            cur = self.db.execute(
                "INSERT INTO inspections (blade_id, bag, content_sha256, date, drone, camera, points_yaml, added_unix_s)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (blade_id, str(bag.resolve()), sha, date, drone, camera,
                 points.read_text() if points.is_file() else None, time.time()))
            return int(cur.lastrowid), True

    # -- analysing --------------------------------------------------------------
    def pending(self, version: str, retry_failed: bool = False) -> list[Inspection]:
        """Inspections with no result of ``version`` (or a failed one, with ``retry_failed``)."""
        skip = "r.id IS NOT NULL" + (" AND r.status = 'ok'" if retry_failed else "")
        rows = self.db.execute(
            "SELECT i.id, t.name, b.name, i.date, i.bag FROM inspections i JOIN blades b ON b.id = i.blade_id "
            "JOIN turbines t ON t.id = b.turbine_id LEFT JOIN results r ON r.inspection_id = i.id AND r.version = ? "
            f"WHERE NOT ({skip}) ORDER BY i.date, t.name, b.name, i.id", (version,)).fetchall()
        return [Inspection(*row) for row in rows]

    def store_result(self, inspection_id: int, version: str, outcome: dict) -> None:
        """One analysis outcome (:func:`bladevib_ros.fleet.task.analyze_inspection`) in one transaction."""
        modal, run = outcome.get("modal"), outcome.get("run")
        telemetry = (run or {}).get("telemetry", {}).get("used")
        with self.db:
            self.db.execute("DELETE FROM results WHERE inspection_id = ? AND version = ?", (inspection_id, version))
            cur = self.db.execute(
                "INSERT INTO results (inspection_id, version, status, error, out_dir, analysed_unix_s, elapsed_s, worker,"
                " modal_json, run_json, telemetry_used) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (inspection_id, version, "ok" if outcome.get("error") is None else "failed", outcome.get("error"),
                 outcome.get("out_dir"), time.time(), outcome.get("elapsed_s"), outcome.get("worker"),
                 json.dumps(modal) if modal is not None else None, json.dumps(run) if run is not None else None,
                 None if telemetry is None else int(bool(telemetry))))
            self.db.executemany(
                "INSERT INTO modes (result_id, number, frequency_hz, frequency_std_hz, damping_ratio, damping_std, flags)"
                " VALUES (?, ?, ?, ?, ?, ?, ?)",
                [(cur.lastrowid, k, m["frequency_hz"], m.get("frequency_std_hz"), m.get("damping_ratio"),
                  m.get("damping_std"), json.dumps(list(m.get("flags") or [])))
                 for k, m in enumerate((modal or {}).get("modes", []), start=1)])

    # -- reporting ----------------------------------------------------------------
    def report_rows(self) -> Iterator[tuple]:
        """Every inspection with the modes of its newest successful result, in turbine/blade/date order.

        Rows: (turbine, blade, inspection id, date, bag, version, out_dir, status, error,
        mode number, frequency_hz, frequency_std_hz, damping_ratio, damping_std, flags JSON);
        the mode columns are NULL for an inspection without modes or result.
        """
        return self.db.execute(
            """
            SELECT t.name, b.name, i.id, i.date, i.bag, n.version, n.out_dir, n.status, n.error,
                   m.number, m.frequency_hz, m.frequency_std_hz, m.damping_ratio, m.damping_std, m.flags
            FROM inspections i JOIN blades b ON b.id = i.blade_id JOIN turbines t ON t.id = b.turbine_id
            LEFT JOIN results n ON n.id = (SELECT r.id FROM results r WHERE r.inspection_id = i.id
                                           ORDER BY r.status = 'ok' DESC, r.analysed_unix_s DESC LIMIT 1)
            LEFT JOIN modes m ON m.result_id = n.id
            ORDER BY t.name, b.name, i.date, i.id, m.number
            """)

    def counts(self) -> dict[str, int]:
        return {table: int(self.db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
                for table in ("sites", "turbines", "blades", "inspections", "results")}
