"""bladevib fleet through the CLI: bad input, a batch on a real Dask scheduler with a worker
killed mid-batch, Ctrl-C and resume, the report of analysed sessions."""
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bladevib_ros.sim import ensure_session

VENV_BIN = Path(sys.executable).parent
BLADEVIB = [sys.executable, "-m", "bladevib_ros.cli"]
SESSION = dict(duration_s=5.0, fps=30.0, width=640, height=360)  # ~6 s of CPU to analyse


def bladevib(*args, cwd, check=True, timeout=600):
    proc = subprocess.run(BLADEVIB + [str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stored(db: Path) -> int:
    with sqlite3.connect(db) as con:
        return con.execute("SELECT COUNT(*) FROM results WHERE status = 'ok'").fetchone()[0]


def stored_modes(db: Path) -> dict:
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT r.inspection_id, r.modal_json FROM results r WHERE status = 'ok'").fetchall()
    return {i: json.loads(m)["modes"] for i, m in rows}


@pytest.fixture(scope="module")
def bag():
    return ensure_session("ideal", **SESSION)


def catalogue_of(bag, folder, blades):
    for turbine, blade in blades:
        bladevib("fleet", "add", bag, "--turbine", turbine, "--blade", blade, "--date", "2024-06-01", cwd=folder)
    return folder / "fleet.sqlite"


@pytest.mark.parametrize("args, message", [
    (["fleet", "add", "nope", "--turbine", "T1", "--blade", "A"], "bag directory not found"),
    (["fleet", "add", "BAG", "--turbine", "T1", "--blade", "A", "--date", "2024-13-01"], "not a date"),
    (["fleet", "add", "BAG", "--turbine", "T/1", "--blade", "A"], "without '/'"),
    (["fleet", "add", "BAG", "--blade", "A"], "--turbine"),
    (["fleet", "analyze"], "no catalogue at fleet.sqlite"),
    (["fleet", "report", "--db", "other.sqlite"], "no catalogue at other.sqlite"),
    (["fleet", "analyze", "--db", "BAG/metadata.yaml"], "not a fleet catalogue"),
    (["fleet"], "required"),
])
def test_bad_input_is_one_line(tmp_path, bag, args, message):
    proc = bladevib(*[str(bag) if a == "BAG" else a.replace("BAG/", f"{bag}/") for a in args], cwd=tmp_path, check=False)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1 and message in proc.stderr and "Traceback" not in proc.stderr


def test_help_does_not_import_dask():
    code = ("import sys; from bladevib_ros import cli\ntry: cli.main(['fleet', 'analyze', '--help'])\n"
            "except SystemExit: pass\nprint(sorted(m for m in ('dask', 'distributed', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "[]"


def test_no_scheduler_there_is_one_line(tmp_path, bag):
    catalogue_of(bag, tmp_path, [("T1", "A")])
    proc = bladevib("fleet", "analyze", "--scheduler", f"tcp://127.0.0.1:{free_port()}", cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "no Dask scheduler at" in proc.stderr and len(proc.stderr.splitlines()) == 1
    proc = bladevib("fleet", "analyze", "--scheduler", "localhost:8786", cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "give an address such as tcp://HOST:8786" in proc.stderr


def _start(cmd, log):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def _stop(procs) -> None:
    """SIGTERM each process, SIGKILL what has not ended 30 s later."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=30)


@pytest.mark.slow
def test_a_worker_killed_mid_batch_loses_nothing(tmp_path, bag):
    """dask scheduler + 2 dask worker processes on localhost; one is SIGKILLed while it analyses."""
    from distributed import Client

    from bladevib_ros.fleet.task import analyze_inspection

    db = catalogue_of(bag, tmp_path, [("T1", "A"), ("T1", "B"), ("T1", "C"), ("T2", "A")])
    port = free_port()
    log = (tmp_path / "cluster.log").open("w")
    dask = str(VENV_BIN / "dask")
    procs = [_start([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], log)]
    address = f"tcp://127.0.0.1:{port}"
    try:
        for name in ("w1", "w2"):
            procs.append(_start([dask, "worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard"], log))
        with Client(address, timeout="60s") as watcher:
            watcher.wait_for_workers(2, timeout=120)
            batch = subprocess.Popen(BLADEVIB + ["fleet", "analyze", "--scheduler", address], cwd=tmp_path,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            victim = None
            deadline = time.monotonic() + 300
            while victim is None and time.monotonic() < deadline:
                workers = watcher.scheduler_info()["workers"]
                busy = watcher.processing()
                victim = next((a for a, w in workers.items() if w["name"] == "w1" and busy.get(a)), None)
                time.sleep(0.2)
            assert victim is not None, "w1 never got a task"
            in_flight = busy[victim]
            procs[1].send_signal(signal.SIGKILL)
            out, err = batch.communicate(timeout=900)
        assert batch.returncode == 0, err
        assert "4 inspections analysed" in out and "0 failed" in out
        assert in_flight  # w1 died with these tasks: they were run again on w2
    finally:
        _stop(procs[::-1])  # the workers before their scheduler (a worker whose scheduler is gone may not close)
        log.close()
    results = stored_modes(db)
    assert sorted(results) == [1, 2, 3, 4]
    with sqlite3.connect(db) as con:
        ran_on = dict(con.execute("SELECT inspection_id, worker FROM results").fetchall())
    for key in in_flight:  # bladevib-<version>-<inspection id>-<folder>
        assert ran_on[int(key.split("-")[2])].endswith("/w2")
    local = analyze_inspection(str(bag), str(tmp_path / "local"))["modal"]["modes"]
    assert all(modes == local for modes in results.values())  # identical to a local run, to the last digit
    report = bladevib("fleet", "report", "--out", tmp_path / "rep", cwd=tmp_path).stdout
    assert "2 turbines, 4 blades, 4 inspections (4 analysed, 0 failed); 0 alarms" in report
    doc = json.loads((tmp_path / "rep" / "fleet.json").read_text())
    t1 = doc["turbines"][0]
    assert t1["id"] == "T1" and [b["id"] for b in t1["blades"]] == ["A", "B", "C"]
    ins = t1["blades"][0]["inspections"][0]
    assert ins["date"] == "2024-06-01" and ins["bag"] == str(bag)
    assert [(m["frequency_hz"], m["frequency_std_hz"], m["flags"]) for m in ins["modes"]] == \
        [(m["frequency_hz"], m["frequency_std_hz"], m["flags"]) for m in local]
    assert (tmp_path / "rep" / ins["report"]).resolve().is_file()
    assert doc["alarms"] == []


@pytest.mark.slow
def test_ctrl_c_stops_and_the_next_run_resumes(tmp_path, bag):
    db = catalogue_of(bag, tmp_path, [("T1", "A"), ("T1", "B"), ("T1", "C")])
    batch = subprocess.Popen(BLADEVIB + ["fleet", "analyze", "--workers", "1"], cwd=tmp_path, start_new_session=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    while stored(db) < 1 and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(batch.pid, signal.SIGINT)  # as Ctrl-C on a terminal: the client and its local workers
    out, err = batch.communicate(timeout=120)
    assert batch.returncode == 130, err
    done = stored(db)
    assert 1 <= done < 3 and f"interrupted: {done} of 3 stored; run it again to resume" in err
    assert "Traceback" not in err
    again = bladevib("fleet", "analyze", "--workers", "1", cwd=tmp_path).stdout
    assert f"{3 - done} inspections analysed" in again and stored(db) == 3
    assert "nothing to do" in bladevib("fleet", "analyze", cwd=tmp_path).stdout
