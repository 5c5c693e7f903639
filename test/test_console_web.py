"""``bladevib console`` on the demo bag in a real headless Chromium: frame, points, traces, modes, a click, a move, the token."""
import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from browser import headless_chrome

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "bags" / "demo"
NEW_POINT = (778.0, 610.0)  # on the blade below P5 (rectified px of the 1280x720 demo)
MOVE_PX = 40  # down the blade; a click within the page's 12 px (~20 image px here) of P6 would leave it where it is


def _console(tmp_path, *extra):
    """Start the console; its URL.

    At a tenth of real time, as a camera would, not in lockstep: the 20 s bag then lasts 200 s
    however loaded the machine is (in lockstep it can end before the page has done its steps);
    a loaded graph drops frames, as live. A 3 s modal window above 4 Hz (the 11.4 Hz mode) so
    the table fills early.
    """
    params = yaml.safe_load((ROOT / "config" / "graph.yaml").read_text())
    params["/**/modal_identifier"]["ros__parameters"].update(window_s=3.0, hop_s=1.0, freq_min_hz=4.0)
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(params))
    with (tmp_path / "console.log").open("w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "bladevib_ros.cli", "console", str(DEMO), "--port", "0",
                                 "--params", str(path), "--duration", "600", "--rate", "0.1", *extra],
                                stdout=subprocess.PIPE, stderr=log, text=True, cwd=tmp_path)
    line = proc.stdout.readline().strip()
    if not line.startswith("console: http://"):
        proc.kill()
        pytest.fail(f"no address line: {line!r}")
    return proc, line.split(" ", 1)[1]


def _stop(proc):
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def test_bad_input_is_one_line(tmp_path):
    for args in (["/no/such/bag"], [str(DEMO), "--points", str(tmp_path / "none.yaml")], [str(DEMO), "--rate", "-1"],
                 [str(DEMO), "--port", "70000"]):
        res = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "console", *args], capture_output=True, text=True,
                             timeout=60)
        assert res.returncode == 2, args
        assert res.stderr.count("\n") == 1 and res.stderr.startswith("bladevib console: error: "), res.stderr
    res = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "graph", "--bag", str(DEMO), "--console", "--port",
                          "70000"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr == "bladevib graph: error: --port must be 0..65535, not 70000\n", res.stderr


def test_token_enforced_off_localhost(tmp_path):
    proc, url = _console(tmp_path, "--host", "0.0.0.0")
    try:
        assert "?token=" in url and url.startswith("http://0.0.0.0:")
        base, token = url.split("?token=")
        for path in ("", "api/state", "frame.jpg", "events"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(base + path, timeout=10)
            assert err.value.code == 403, path
        req = urllib.request.Request(base + "api/points", data=json.dumps({"x": 700, "y": 600}).encode(),
                                     headers={"Content-Type": "application/json"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 403
        with urllib.request.urlopen(f"{base}api/state?token={token}", timeout=10) as resp:
            assert len(json.loads(resp.read())["points"]) == 7  # nothing was added
    finally:
        _stop(proc)


@pytest.fixture
def browser():
    drv = headless_chrome(1600, 1000)
    yield drv
    drv.quit()


@pytest.mark.slow  # 40-90 s: the bag is played at a tenth of real time
def test_console_live_frame_traces_modes_click_move(tmp_path, browser):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    proc, url = _console(tmp_path)
    try:
        browser.get(url)
        wait = WebDriverWait(browser, 180, poll_frequency=0.2)
        testid = lambda name: browser.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')  # noqa: E731
        for name in ("frame", "traces", "spectrum", "modes", "telemetry", "alarms"):
            assert testid(name).is_displayed(), name
        frame = testid("frame")
        wait.until(lambda d: d.execute_script("const f = arguments[0]; return f.complete && f.naturalWidth", frame) == 640)
        samples = lambda: int(testid("traces").get_attribute("data-samples") or 0)  # noqa: E731
        wait.until(lambda d: samples() > 20)
        first = samples()
        wait.until(lambda d: samples() > first + 20)  # the traces grow
        assert frame.get_attribute("data-points") == "7"
        # the first 3 s window (a click starts a new one)
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, '[data-testid="modes"] tbody tr')) >= 1)
        first_mode_hz = float(browser.execute_script(  # one read: the table is redrawn with every update
            "return document.querySelector('[data-testid=\"modes\"] tbody tr td').textContent"))
        assert 0.5 < first_mode_hz < 15  # the demo's modes are 2.58 and 11.36 Hz
        # the click: rectified (778, 610) on the frame shown at its element's size
        scale = frame.size["width"] / 1280
        ActionChains(browser).move_to_element_with_offset(
            frame, int((NEW_POINT[0] + 0.5 - 640) * scale), int((NEW_POINT[1] + 0.5 - 360) * scale)).click().perform()
        wait.until(lambda d: "added P6" in testid("status").text or "error" in testid("status").get_attribute("class"))
        assert "added P6" in testid("status").text, testid("status").text
        # P6 gets displacements: its column in the page's traces fills
        wait.until(lambda d: d.execute_script(
            "const k = traces.ids.indexOf('P6'); return k >= 0 && traces.v.filter(r => r[k] !== null).length") > 5)
        assert int(testid("spectrum").get_attribute("data-bins")) > 10
        with urllib.request.urlopen(url + "api/state", timeout=10) as resp:
            state = json.loads(resp.read())
        added = [p for p in state["points"] if p["id"] == "P6"][0]
        assert abs(added["x"] - NEW_POINT[0]) < 3 and abs(added["y"] - NEW_POINT[1]) < 3
        assert state["clicks"][0]["latency_s"] is not None
        # a move: a click on P6 selects it, the next one puts it MOVE_PX lower. The blade swings ~15 px
        # at 2.6 Hz, so P6 is clicked where the page itself has it at that moment (tracked, else where put)
        click = lambda x, y: ActionChains(browser).move_to_element_with_offset(  # noqa: E731
            frame, int((x + 0.5 - 640) * scale), int((y + 0.5 - 360) * scale)).click().perform()
        for _ in range(5):  # a miss adds a point instead; the next try aims again
            p6 = browser.execute_script("const k = state.points.findIndex(p => p.id === 'P6'); "
                                        "return state.tracked[k] || [state.points[k].x, state.points[k].y];")
            click(*p6)
            if frame.get_attribute("data-selected") == "P6":
                break
        assert frame.get_attribute("data-selected") == "P6", testid("status").text
        click(p6[0], p6[1] + MOVE_PX)
        wait.until(lambda d: "moved P6" in testid("status").text or "error" in testid("status").get_attribute("class"))
        assert "moved P6" in testid("status").text, testid("status").text
        with urllib.request.urlopen(url + "api/state", timeout=10) as resp:
            moved = [p for p in json.loads(resp.read())["points"] if p["id"] == "P6"][0]
        assert abs(moved["y"] - (p6[1] + MOVE_PX)) < 3 and abs(moved["x"] - p6[0]) < 3
        wait.until(lambda d: json.loads(urllib.request.urlopen(url + "api/state", timeout=10).read())["clicks"][-1][
            "latency_s"] is not None)  # the moved point has displacements again
        shot = tmp_path / "console.png"
        browser.save_screenshot(str(shot))
        img = cv2.imread(str(shot))
        r = frame.rect
        x0, y0 = int(r["x"]), int(r["y"])
        inside = img[y0:y0 + int(r["height"]), x0:x0 + int(r["width"])].astype(int)
        green = (inside[..., 1] > 150) & (inside[..., 2] < 120) & (inside[..., 0] < 120)
        assert green.sum() > 200, green.sum()  # the tracked points' squares (confidence colours) are drawn
        assert float(np.std(img)) > 10
        if os.environ.get("BLADEVIB_KEEP_SCREENSHOT"):  # docs/img/console.png is made this way
            shutil.copy(shot, os.environ["BLADEVIB_KEEP_SCREENSHOT"])
    except Exception as err:  # what the graph said, not only what the page shows
        log = (tmp_path / "console.log").read_text().splitlines()
        raise AssertionError(f"{err!r}\n--- console log (last 30 lines):\n" + "\n".join(log[-30:])) from err
    finally:
        _stop(proc)
