"""The fleet catalogue: sites, turbines, blades, inspections and their results, in any SQL database.

An SQLite file by default (no server, no setup); any SQLAlchemy URL for a team,
e.g. ``postgresql://user@host/fleet`` (psycopg). The schema evolves by numbered
migrations, each one transaction; the version is SQLite's ``PRAGMA user_version``
or a ``schema_version`` table elsewhere. Results are kept per software version,
so re-analysing with a newer release keeps the old numbers beside the new.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import text

from bladevib_ros.errors import InputError

DEFAULT_DB = "fleet.sqlite"


def _create_v1(conn: sa.Connection) -> None:
    """Sites, turbines, blades, inspections, results (per software version) and their modes."""
    md = sa.MetaData()
    key = dict(primary_key=True, autoincrement=True)
    sa.Table("sites", md, sa.Column("id", sa.Integer, **key), sa.Column("name", sa.Text, nullable=False, unique=True))
    sa.Table("turbines", md, sa.Column("id", sa.Integer, **key),
             sa.Column("site_id", sa.Integer, sa.ForeignKey("sites.id"), nullable=False),
             sa.Column("name", sa.Text, nullable=False, unique=True))
    sa.Table("blades", md, sa.Column("id", sa.Integer, **key),
             sa.Column("turbine_id", sa.Integer, sa.ForeignKey("turbines.id"), nullable=False),
             sa.Column("name", sa.Text, nullable=False), sa.UniqueConstraint("turbine_id", "name"))
    sa.Table("inspections", md, sa.Column("id", sa.Integer, **key),
             sa.Column("blade_id", sa.Integer, sa.ForeignKey("blades.id"), nullable=False),
             sa.Column("bag", sa.Text, nullable=False), sa.Column("content_sha256", sa.Text, nullable=False),
             sa.Column("date", sa.Text, nullable=False), sa.Column("drone", sa.Text), sa.Column("camera", sa.Text),
             sa.Column("points_yaml", sa.Text), sa.Column("added_unix_s", sa.Double, nullable=False),
             sa.UniqueConstraint("blade_id", "content_sha256"),
             sa.Index("inspections_blade", "blade_id", "date"))
    sa.Table("results", md, sa.Column("id", sa.Integer, **key),
             sa.Column("inspection_id", sa.Integer, sa.ForeignKey("inspections.id"), nullable=False),
             sa.Column("version", sa.Text, nullable=False), sa.Column("status", sa.Text, nullable=False),
             sa.Column("error", sa.Text), sa.Column("out_dir", sa.Text),
             sa.Column("analysed_unix_s", sa.Double, nullable=False), sa.Column("elapsed_s", sa.Double),
             sa.Column("worker", sa.Text), sa.Column("modal_json", sa.Text), sa.Column("run_json", sa.Text),
             sa.Column("telemetry_used", sa.Integer),
             sa.CheckConstraint("status IN ('ok', 'failed')"), sa.UniqueConstraint("inspection_id", "version"))
    sa.Table("modes", md,
             sa.Column("result_id", sa.Integer, sa.ForeignKey("results.id", ondelete="CASCADE"), primary_key=True),
             sa.Column("number", sa.Integer, primary_key=True, autoincrement=False),
             sa.Column("frequency_hz", sa.Double, nullable=False), sa.Column("frequency_std_hz", sa.Double),
             sa.Column("damping_ratio", sa.Double), sa.Column("damping_std", sa.Double),
             sa.Column("flags", sa.Text, nullable=False))
    md.create_all(conn)


def _add_conditions_v2(conn: sa.Connection) -> None:
    """The conditions of an inspection that move frequencies: air temperature and the blade's azimuth."""
    double = sa.Double().compile(dialect=conn.dialect)
    for column in ("temperature_c", "blade_azimuth_deg"):
        conn.execute(text(f"ALTER TABLE inspections ADD COLUMN {column} {double}"))


#: migration k brings schema version k to k + 1; never edit one that has shipped, append a new one
MIGRATIONS: tuple[Callable[[sa.Connection], None], ...] = (_create_v1, _add_conditions_v2)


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


def database_url(db: str | Path) -> sa.URL:
    """``db`` as an SQLAlchemy URL: a path is an SQLite file, anything with ``://`` a URL."""
    text_ = str(db)
    if "://" not in text_:
        return sa.URL.create("sqlite", database=text_)
    try:
        return sa.make_url(text_)
    except sa.exc.ArgumentError:
        raise InputError(f"--db {text_}: not a file path or an SQLAlchemy URL such as "
                         "postgresql://USER@HOST/DB") from None


def _sqlite_engine(url: sa.URL) -> sa.Engine:
    engine = sa.create_engine(url, connect_args={"timeout": 30.0})

    @sa.event.listens_for(engine, "connect")
    def _connect(dbapi_conn, _record):
        dbapi_conn.isolation_level = None  # SQLAlchemy's BEGIN below, so DDL is transactional too
        dbapi_conn.execute("PRAGMA foreign_keys = ON")
        dbapi_conn.execute("PRAGMA journal_mode = WAL")  # a report may read while analyze writes

    @sa.event.listens_for(engine, "begin")
    def _begin(conn):
        conn.exec_driver_sql("BEGIN")

    return engine


class Catalogue:
    """An open catalogue; every public method is one transaction.

    ``db``: a file path or ``sqlite:///PATH`` (created when missing), or an SQLAlchemy URL of a
    server database (its tables are created in it). With ``create=False`` a catalogue that does
    not exist yet is an error instead.
    """

    def __init__(self, db: str | Path, create: bool = True):
        self.url = database_url(db)
        self.name = self.url.render_as_string(hide_password=True)  # for messages
        self.path = self._file()  # None for a server database
        if self.path is not None:
            self.name = str(self.path)
        if self.path is not None and not create and not self.path.is_file():
            raise InputError(f"no catalogue at {self.path} (bladevib fleet add creates it)")
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.engine = _sqlite_engine(self.url) if self.path is not None else sa.create_engine(self.url)
        except (sa.exc.NoSuchModuleError, ModuleNotFoundError) as exc:
            raise InputError(f"--db {self.name}: no driver for this database ({exc})") from None
        try:
            self._migrate(create)
        except sa.exc.OperationalError as exc:
            self.engine.dispose()
            raise InputError(f"--db {self.name}: cannot open it ({str(exc.orig).strip().splitlines()[0]})") from None
        except sa.exc.DatabaseError as exc:
            self.engine.dispose()
            raise InputError(f"{self.name}: not a fleet catalogue ({str(exc.orig).strip().splitlines()[0]})") from None
        except InputError:
            self.engine.dispose()
            raise

    def _file(self) -> Path | None:
        if self.url.get_backend_name() != "sqlite":
            return None
        if not self.url.database or self.url.database == ":memory:":
            raise InputError(f"--db {self.name}: give an SQLite file, e.g. sqlite:///fleet.sqlite")
        path = Path(self.url.database)
        if path.is_dir():
            raise InputError(f"--db {path} is a folder, not a catalogue file")
        return path

    @property
    def folder(self) -> Path:
        """Where outputs go by default: beside an SQLite file, else the working folder."""
        return self.path.resolve().parent if self.path is not None else Path.cwd()

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Catalogue:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sa.Connection]:
        """A connection in one transaction: committed on success, rolled back on an exception."""
        with self.engine.begin() as conn:
            yield conn

    # -- schema -----------------------------------------------------------------
    @property
    def schema_version(self) -> int:
        with self.engine.connect() as conn:
            return _schema_version(conn)

    def _migrate(self, create: bool) -> None:
        with self.transaction() as conn:
            if conn.dialect.name == "postgresql":  # two clients opening a new database migrate one after the other
                conn.execute(text("SELECT pg_advisory_xact_lock(7215032)"))
            version = _schema_version(conn)
            if version == 0 and not create:
                raise InputError(f"no catalogue at {self.name} (bladevib fleet add creates it)")
            if version > len(MIGRATIONS):
                raise InputError(f"{self.name}: catalogue schema {version} is newer than this bladevib "
                                 f"({len(MIGRATIONS)}); upgrade bladevib")
            for number in range(version, len(MIGRATIONS)):
                MIGRATIONS[number](conn)
                _set_schema_version(conn, number + 1)

    # -- adding ---------------------------------------------------------------
    @staticmethod
    def _id(conn: sa.Connection, table: str, where: dict, insert: dict | None = None) -> int:
        cond = " AND ".join(f"{k} = :{k}" for k in where)
        found = conn.execute(text(f"SELECT id FROM {table} WHERE {cond}"), where).scalar()
        if found is not None:
            return int(found)
        values = {**where, **(insert or {})}
        return int(conn.execute(text(f"INSERT INTO {table} ({', '.join(values)}) "
                                     f"VALUES ({', '.join(':' + k for k in values)}) RETURNING id"), values).scalar_one())

    def add_inspection(self, bag: Path, turbine: str, blade: str, date: str, site: str = "default",
                       drone: str | None = None, camera: str | None = None, sha256: str | None = None,
                       temperature_c: float | None = None, blade_azimuth_deg: float | None = None) -> tuple[int, bool]:
        """(inspection id, True when new); the same bag content for the same blade is added once.

        ``temperature_c`` (air, °C) and ``blade_azimuth_deg`` (0 = pointing up) are the conditions
        that move frequencies; None when not recorded.
        """
        points = bag / "points.yaml"
        sha = sha256 or bag_sha256(bag)
        with self.transaction() as conn:
            site_id = self._id(conn, "sites", {"name": site})
            row = conn.execute(text("SELECT t.id, s.name FROM turbines t JOIN sites s ON s.id = t.site_id "
                                    "WHERE t.name = :turbine"), {"turbine": turbine}).first()
            if row and row[1] != site:
                raise InputError(f"turbine {turbine} is already at site {row[1]}, not {site}")
            turbine_id = int(row[0]) if row else self._id(conn, "turbines", {"name": turbine}, {"site_id": site_id})
            blade_id = self._id(conn, "blades", {"turbine_id": turbine_id, "name": blade})
            found = conn.execute(text("SELECT id FROM inspections WHERE blade_id = :b AND content_sha256 = :sha"),
                                 {"b": blade_id, "sha": sha}).scalar()
            if found is not None:
                return int(found), False
            new = conn.execute(text(
                "INSERT INTO inspections (blade_id, bag, content_sha256, date, drone, camera, points_yaml, added_unix_s,"
                " temperature_c, blade_azimuth_deg) VALUES (:blade_id, :bag, :sha, :date, :drone, :camera, :points,"
                " :added, :temperature_c, :azimuth) RETURNING id"),
                {"blade_id": blade_id, "bag": str(bag.resolve()), "sha": sha, "date": date, "drone": drone,
                 "camera": camera, "points": points.read_text() if points.is_file() else None, "added": time.time(),
                 "temperature_c": temperature_c, "azimuth": blade_azimuth_deg}).scalar_one()
            return int(new), True

    # -- analysing --------------------------------------------------------------
    def pending(self, version: str, retry_failed: bool = False) -> list[Inspection]:
        """Inspections with no result of ``version`` (or a failed one, with ``retry_failed``)."""
        skip = "r.id IS NOT NULL" + (" AND r.status = 'ok'" if retry_failed else "")
        with self.transaction() as conn:
            rows = conn.execute(text(
                "SELECT i.id, t.name, b.name, i.date, i.bag FROM inspections i JOIN blades b ON b.id = i.blade_id "
                "JOIN turbines t ON t.id = b.turbine_id "
                "LEFT JOIN results r ON r.inspection_id = i.id AND r.version = :version "
                f"WHERE NOT ({skip}) ORDER BY i.date, t.name, b.name, i.id"), {"version": version}).all()
        return [Inspection(*row) for row in rows]

    def store_result(self, inspection_id: int, version: str, outcome: dict) -> None:
        """One analysis outcome (:func:`bladevib_ros.fleet.task.analyze_inspection`) in one transaction."""
        modal, run = outcome.get("modal"), outcome.get("run")
        telemetry = (run or {}).get("telemetry", {}).get("used")
        key = {"ins": inspection_id, "version": version}
        with self.transaction() as conn:
            conn.execute(text("DELETE FROM results WHERE inspection_id = :ins AND version = :version"), key)
            result_id = conn.execute(text(
                "INSERT INTO results (inspection_id, version, status, error, out_dir, analysed_unix_s, elapsed_s, worker,"
                " modal_json, run_json, telemetry_used) VALUES (:ins, :version, :status, :error, :out_dir, :now,"
                " :elapsed, :worker, :modal, :run, :telemetry) RETURNING id"),
                {**key, "status": "ok" if outcome.get("error") is None else "failed", "error": outcome.get("error"),
                 "out_dir": outcome.get("out_dir"), "now": time.time(), "elapsed": outcome.get("elapsed_s"),
                 "worker": outcome.get("worker"), "modal": json.dumps(modal) if modal is not None else None,
                 "run": json.dumps(run) if run is not None else None,
                 "telemetry": None if telemetry is None else int(bool(telemetry))}).scalar_one()
            modes = [{"r": result_id, "k": k, "f": m["frequency_hz"], "f_std": m.get("frequency_std_hz"),
                      "zeta": m.get("damping_ratio"), "zeta_std": m.get("damping_std"),
                      "flags": json.dumps(list(m.get("flags") or []))}
                     for k, m in enumerate((modal or {}).get("modes", []), start=1)]
            if modes:
                conn.execute(text("INSERT INTO modes (result_id, number, frequency_hz, frequency_std_hz, damping_ratio,"
                                  " damping_std, flags) VALUES (:r, :k, :f, :f_std, :zeta, :zeta_std, :flags)"), modes)

    # -- reporting ----------------------------------------------------------------
    def report_rows(self) -> list[sa.Row]:
        """Every inspection with the modes of its newest successful result, in turbine/blade/date order.

        Rows: (turbine, blade, inspection id, date, bag, version, out_dir, status, error,
        temperature_c, blade_azimuth_deg, mode number, frequency_hz, frequency_std_hz,
        damping_ratio, damping_std, flags JSON); the mode columns are NULL for an inspection
        without modes or result.
        """
        with self.transaction() as conn:
            return conn.execute(text(
                """
                SELECT t.name, b.name, i.id, i.date, i.bag, n.version, n.out_dir, n.status, n.error,
                       i.temperature_c, i.blade_azimuth_deg,
                       m.number, m.frequency_hz, m.frequency_std_hz, m.damping_ratio, m.damping_std, m.flags
                FROM inspections i JOIN blades b ON b.id = i.blade_id JOIN turbines t ON t.id = b.turbine_id
                LEFT JOIN results n ON n.id = (SELECT r.id FROM results r WHERE r.inspection_id = i.id
                                               ORDER BY (r.status = 'ok') DESC, r.analysed_unix_s DESC LIMIT 1)
                LEFT JOIN modes m ON m.result_id = n.id
                ORDER BY t.name, b.name, i.date, i.id, m.number
                """)).all()

    def counts(self) -> dict[str, int]:
        with self.transaction() as conn:
            return {table: int(conn.execute(text(f"SELECT COUNT(*) FROM {table}")).scalar_one())
                    for table in ("sites", "turbines", "blades", "inspections", "results")}


def _schema_version(conn: sa.Connection) -> int:
    if conn.dialect.name == "sqlite":
        return int(conn.exec_driver_sql("PRAGMA user_version").scalar_one())
    if not sa.inspect(conn).has_table("schema_version"):
        return 0
    return int(conn.execute(text("SELECT MAX(version) FROM schema_version")).scalar() or 0)


def _set_schema_version(conn: sa.Connection, version: int) -> None:
    if conn.dialect.name == "sqlite":
        conn.exec_driver_sql(f"PRAGMA user_version = {int(version)}")
        return
    conn.execute(text("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)"))
    conn.execute(text("DELETE FROM schema_version"))
    conn.execute(text("INSERT INTO schema_version (version) VALUES (:v)"), {"v": version})
