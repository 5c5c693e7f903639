"""Fleet catalogue (SQLite, migrations, versions) and the report document on synthetic rows."""
import json
import os
import sqlite3

import pytest

from bladevib_ros.bench.fleet import synthetic_catalogue
from bladevib_ros.errors import InputError
from bladevib_ros.fleet import catalogue as cat_mod
from bladevib_ros.fleet.catalogue import Catalogue
from bladevib_ros.fleet.html import write_fleet_html
from bladevib_ros.fleet.report import fleet_document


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


def test_add_is_idempotent_by_content_and_keeps_the_metadata(tmp_path):
    bag = fake_bag(tmp_path / "b1")
    with Catalogue(tmp_path / "f.sqlite") as cat:
        first = cat.add_inspection(bag, "T1", "A", cat_mod.bag_date(bag), drone="M300", camera="P1")
        assert first[1] and cat.add_inspection(bag, "T1", "A", "2024-06-01") == (first[0], False)
        assert cat.add_inspection(bag, "T1", "B", "2024-06-01")[1]  # the same file for another blade: another inspection
        (bag / "data.mcap").write_text("changed")
        assert cat.add_inspection(bag, "T1", "A", "2024-07-01")[1]  # new content: a new inspection
        row = cat.db.execute("SELECT date, drone, camera, points_yaml, length(content_sha256) FROM inspections "
                             "WHERE id = ?", (first[0],)).fetchone()
        assert row == ("2024-06-01", "M300", "P1", "points: []\n", 64)
        with pytest.raises(InputError, match="already at site"):
            cat.add_inspection(bag, "T1", "C", "2024-06-01", site="north")


def test_results_are_kept_per_version_and_pending_follows_them(tmp_path):
    bag = fake_bag(tmp_path / "b1")
    with Catalogue(tmp_path / "f.sqlite") as cat:
        ins, _ = cat.add_inspection(bag, "T1", "A", "2024-06-01")
        assert [i.id for i in cat.pending("0.1.0")] == [ins]
        cat.store_result(ins, "0.1.0", outcome(2.58, 11.36))
        assert cat.pending("0.1.0") == [] and [i.id for i in cat.pending("0.2.0")] == [ins]
        cat.store_result(ins, "0.2.0", {"error": "bag directory not found", "out_dir": None})
        assert cat.pending("0.2.0") == [] and [i.id for i in cat.pending("0.2.0", retry_failed=True)] == [ins]
        assert cat.counts()["results"] == 2
        rows = list(cat.report_rows())  # the newest *successful* result is reported
        assert [(r[5], r[9], r[10]) for r in rows] == [("0.1.0", 1, 2.58), ("0.1.0", 2, 11.36)]


def test_a_new_file_is_migrated_and_a_newer_one_refused(tmp_path):
    path = tmp_path / "f.sqlite"
    with Catalogue(path) as cat:
        assert cat.schema_version == len(cat_mod.MIGRATIONS)
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.commit()
    db.close()
    with pytest.raises(InputError, match="newer than this bladevib"):
        Catalogue(path)
    with pytest.raises(InputError, match="only SQLite catalogues"):
        Catalogue("postgresql://fleet@db/fleet")
    with Catalogue(f"sqlite:///{tmp_path / 'url.sqlite'}") as cat:  # the URL form names the file
        assert cat.path == tmp_path / "url.sqlite" and cat.path.is_file()
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(InputError, match="not a fleet catalogue"):
        Catalogue(tmp_path / "junk.sqlite")


def test_report_of_ten_thousand_inspections_finds_the_damaged_blade(tmp_path):
    cat = synthetic_catalogue(tmp_path / "f.sqlite", n_turbines=334, inspections_per_blade=10)  # 10 020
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
