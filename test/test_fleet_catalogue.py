"""Fleet catalogue (SQLite and a real PostgreSQL server, migrations, versions) and the report document."""
import itertools
import json
import os
import sqlite3
import subprocess
import sys

import pytest
from pg_server import new_database, postgres_server
from sqlalchemy import text

from bladevib_ros.bench.fleet import synthetic_catalogue
from bladevib_ros.errors import InputError
from bladevib_ros.fleet import catalogue as cat_mod
from bladevib_ros.fleet.catalogue import Catalogue
from bladevib_ros.fleet.html import write_fleet_html
from bladevib_ros.fleet.report import fleet_document

_names = itertools.count()


@pytest.fixture(scope="module")
def pg_server():
    with postgres_server() as url:
        yield url


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    """A new, empty catalogue location: an SQLite file, or a database on a real PostgreSQL server."""
    if request.param == "sqlite":
        return tmp_path / "f.sqlite"
    return new_database(request.getfixturevalue("pg_server"), f"fleet{next(_names)}")


def fake_bag(folder, text="x"):
    folder.mkdir(parents=True)
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  starting_time:\n"
                                          "    nanoseconds_since_epoch: 1717200000000000000\n")
    (folder / "data.mcap").write_text(text)
    (folder / "points.yaml").write_text("points: []\n")
    return folder


def outcome(*freqs_hz, rel_std=0.002, out_dir="/r"):
    modes = [{"frequency_hz": f, "damping_ratio": 0.01, "frequency_std_hz": rel_std * f, "flags": []} for f in freqs_hz]
    return {"error": None, "out_dir": out_dir, "modal": {"modes": modes}, "run": {"telemetry": {"used": True}},
            "elapsed_s": 1.0, "worker": "w"}


def test_add_is_idempotent_by_content_and_keeps_the_metadata(tmp_path, db):
    bag = fake_bag(tmp_path / "b1")
    with Catalogue(db) as cat:
        first = cat.add_inspection(bag, "T1", "A", cat_mod.bag_date(bag), drone="M300", camera="P1")
        assert first[1] and cat.add_inspection(bag, "T1", "A", "2024-06-01") == (first[0], False)
        assert cat.add_inspection(bag, "T1", "B", "2024-06-01")[1]  # the same file for another blade: another inspection
        (bag / "data.mcap").write_text("changed")
        assert cat.add_inspection(bag, "T1", "A", "2024-07-01")[1]  # new content: a new inspection
        with cat.transaction() as conn:
            row = conn.execute(text("SELECT date, drone, camera, points_yaml, length(content_sha256) FROM inspections "
                                    "WHERE id = :id"), {"id": first[0]}).one()
        assert tuple(row) == ("2024-06-01", "M300", "P1", "points: []\n", 64)
        with pytest.raises(InputError, match="already at site"):
            cat.add_inspection(bag, "T1", "C", "2024-06-01", site="north")


def test_results_are_kept_per_version_and_pending_follows_them(tmp_path, db):
    bag = fake_bag(tmp_path / "b1")
    with Catalogue(db) as cat:
        ins, _ = cat.add_inspection(bag, "T1", "A", "2024-06-01")
        assert [i.id for i in cat.pending("0.1.0")] == [ins]
        cat.store_result(ins, "0.1.0", outcome(2.58, 11.36))
        assert cat.pending("0.1.0") == [] and [i.id for i in cat.pending("0.2.0")] == [ins]
        cat.store_result(ins, "0.2.0", {"error": "bag directory not found", "out_dir": None})
        assert cat.pending("0.2.0") == [] and [i.id for i in cat.pending("0.2.0", retry_failed=True)] == [ins]
        assert cat.counts()["results"] == 2
        rows = cat.report_rows()  # the newest *successful* result is reported
        assert [(r[5], r[11], r[12]) for r in rows] == [("0.1.0", 1, 2.58), ("0.1.0", 2, 11.36)]
        cat.store_result(ins, "0.1.0", outcome(2.5812345678901))  # analysed again: replaces its modes too
        assert [(r[5], r[11], r[12]) for r in cat.report_rows()] == [("0.1.0", 1, 2.5812345678901)]  # doubles


#: the schema-1 DDL of the bladevib releases that wrote SQLite with the stdlib (PRAGMA user_version = 1)
SQLITE_SCHEMA_1 = """
CREATE TABLE sites (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE);
CREATE TABLE turbines (id INTEGER PRIMARY KEY, site_id INTEGER NOT NULL REFERENCES sites(id), name TEXT NOT NULL UNIQUE);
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
                    damping_ratio REAL, damping_std REAL, flags TEXT NOT NULL, PRIMARY KEY (result_id, number));
CREATE INDEX inspections_blade ON inspections (blade_id, date);
PRAGMA user_version = 1;
"""


def test_a_schema_1_catalogue_is_migrated_keeping_its_data(tmp_path, db, monkeypatch):
    monkeypatch.setattr(cat_mod, "MIGRATIONS", cat_mod.MIGRATIONS[:1])  # the bladevib of schema 1
    with Catalogue(db) as cat:
        assert cat.schema_version == 1
        with cat.transaction() as conn:  # what that bladevib's add and analyze wrote
            for sql in ("INSERT INTO sites (name) VALUES ('default')",
                        "INSERT INTO turbines (site_id, name) VALUES (1, 'T1')",
                        "INSERT INTO blades (turbine_id, name) VALUES (1, 'A')",
                        "INSERT INTO inspections (blade_id, bag, content_sha256, date, added_unix_s) "
                        "VALUES (1, '/b1', 'h1', '2024-06-01', 0)"):
                conn.execute(text(sql))
        ins = 1
        cat.store_result(ins, "0.1.0", outcome(2.58))
    monkeypatch.undo()
    with Catalogue(db, create=False) as cat:
        assert cat.schema_version == len(cat_mod.MIGRATIONS) == 2
        assert [(r[2], r[9], r[12]) for r in cat.report_rows()] == [(ins, None, 2.58)]  # no temperature then
        new, _ = cat.add_inspection(fake_bag(tmp_path / "b2", "y"), "T1", "A", "2025-01-10", temperature_c=-4.5)
        assert [(r[2], r[9]) for r in cat.report_rows()] == [(ins, None), (new, -4.5)]


def test_a_file_of_the_stdlib_releases_is_migrated(tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as con:
        con.executescript(SQLITE_SCHEMA_1)
        con.execute("INSERT INTO sites VALUES (1, 'default')")
        con.execute("INSERT INTO turbines VALUES (1, 1, 'T1')")
        con.execute("INSERT INTO blades VALUES (1, 1, 'A')")
        con.execute("INSERT INTO inspections VALUES (1, 1, '/b', 'h', '2023-06-01', NULL, NULL, NULL, 0)")
    con.close()
    with Catalogue(path, create=False) as cat:
        assert cat.schema_version == 2 and cat.counts()["inspections"] == 1
        ins, new = cat.add_inspection(fake_bag(tmp_path / "b"), "T1", "A", "2024-06-01", temperature_c=21.0)
        assert new and ins == 2 and cat.report_rows()[1][9] == 21.0


def test_a_newer_schema_is_refused(db):
    with Catalogue(db) as cat:
        assert cat.schema_version == len(cat_mod.MIGRATIONS)
        with cat.transaction() as conn:
            if conn.dialect.name == "sqlite":
                conn.exec_driver_sql("PRAGMA user_version = 99")
            else:
                conn.execute(text("UPDATE schema_version SET version = 99"))
    with pytest.raises(InputError, match="newer than this bladevib"):
        Catalogue(db)


def test_bad_server_catalogues_are_one_line_errors(pg_server):
    with pytest.raises(InputError, match="no catalogue at postgresql://bladevib@"):
        Catalogue(new_database(pg_server, "empty"), create=False)
    with pytest.raises(InputError, match=r'cannot open it .*role "nobody" does not exist') as err:
        Catalogue(pg_server.replace("bladevib@", "nobody:secret@") + "/postgres")
    assert "secret" not in str(err.value) and "nobody:***@" in str(err.value)


def test_bad_catalogues_are_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="no catalogue at"):
        Catalogue(tmp_path / "none.sqlite", create=False)
    assert not (tmp_path / "none.sqlite").exists()
    with pytest.raises(InputError, match="no driver for this database"):
        Catalogue("mysql+nosuchdriver://u@h/db")
    with pytest.raises(InputError, match="give an SQLite file"):
        Catalogue("sqlite://")
    with Catalogue(f"sqlite:///{tmp_path / 'url.sqlite'}") as cat:  # the URL form names the file
        assert cat.path == tmp_path / "url.sqlite" and cat.path.is_file()
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(InputError, match="not a fleet catalogue"):
        Catalogue(tmp_path / "junk.sqlite")


def test_cli_add_and_report_on_postgresql(tmp_path, pg_server):
    bag = fake_bag(tmp_path / "bag")
    url = new_database(pg_server, "cli")
    cli = [sys.executable, "-m", "bladevib_ros.cli", "fleet"]
    add = subprocess.run(cli + ["add", str(bag), "--turbine", "T1", "--blade", "A", "--temperature-c", "-3.5",
                                "--db", url], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert add.returncode == 0 and "T1/A" in add.stdout and "added (inspection 1)" in add.stdout, add.stderr
    rep = subprocess.run(cli + ["report", "--db", url, "--out", str(tmp_path / "rep")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0 and "1 turbines, 1 blades, 1 inspections (0 analysed, 0 failed)" in rep.stdout
    ins = json.loads((tmp_path / "rep" / "fleet.json").read_text())["turbines"][0]["blades"][0]["inspections"][0]
    assert ins["temperature_c"] == -3.5 and ins["status"] == "pending" and not (tmp_path / "fleet.sqlite").exists()
    bad = subprocess.run(cli + ["add", str(bag), "--turbine", "T1", "--blade", "A", "--temperature-c", "nan"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1 and "not an air temperature" in bad.stderr


def test_report_of_ten_thousand_inspections_finds_the_damaged_blade(tmp_path, db):
    cat = synthetic_catalogue(db, n_turbines=334, inspections_per_blade=10)  # 10 020
    doc = fleet_document(cat.report_rows(), tmp_path)  # its speed is `bladevib bench --only fleet`'s to judge
    assert doc["summary"]["inspections"] == 10_020
    assert {(a["turbine"], a["blade"], a["mode"], a["kind"]) for a in doc["alarms"]} == \
        {("T0003", "B", 1, "sister"), ("T0003", "B", 1, "baseline")}
    a = doc["alarms"][0]
    assert a["change_pct"] == pytest.approx(-1.0, abs=0.15) and a["sigma"] <= -3
    link = os.path.normpath(tmp_path / a["report"])  # relative to the page, so the folder can move
    assert not os.path.isabs(a["report"]) and link.startswith("/r/") and link.endswith("/report.html")
    path = tmp_path / "fleet.html"
    write_fleet_html(doc, path)
    html = path.read_text()
    assert html.index("Alarms") < html.index("T0000") and "http" not in html and "<script" not in html
    assert html.count("<details>") == 334 * 3 and html.count('class=alarm') >= 2
    assert json.loads(json.dumps(doc))["turbines"][3]["blades"][1]["inspections"][-1]["baseline"][0]["mode"] == 1


@pytest.mark.slow
def test_cli_add_analyze_report_on_postgresql(tmp_path, pg_server):
    """add → analyze (a LocalCluster of 1 worker) → report with the catalogue on PostgreSQL."""
    from bladevib_ros.sim import ensure_session

    bag = ensure_session("ideal", duration_s=5.0, fps=30.0, width=640, height=360)
    url = new_database(pg_server, "analyze")
    cli = [sys.executable, "-m", "bladevib_ros.cli", "fleet"]

    def run(*args):
        proc = subprocess.run(cli + [str(a) for a in args], cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    run("add", bag, "--turbine", "T1", "--blade", "A", "--db", url, "--temperature-c", "8")
    assert "1 inspections analysed" in run("analyze", "--workers", "1", "--db", url)
    assert (tmp_path / "fleet_results").is_dir()  # a server catalogue's outputs go to the working folder
    assert "nothing to do" in run("analyze", "--db", url)
    run("report", "--db", url, "--out", "rep")
    ins = json.loads((tmp_path / "rep" / "fleet.json").read_text())["turbines"][0]["blades"][0]["inspections"][0]
    with Catalogue(url, create=False) as cat, cat.transaction() as conn:
        stored = json.loads(conn.execute(text("SELECT modal_json FROM results")).scalar_one())["modes"]
    assert ins["status"] == "ok" and ins["temperature_c"] == 8.0 and len(ins["modes"]) == len(stored) >= 1
    assert [m["frequency_hz"] for m in ins["modes"]] == [m["frequency_hz"] for m in stored]
    assert (tmp_path / "rep" / ins["report"]).resolve().is_file()
