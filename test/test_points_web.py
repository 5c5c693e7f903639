"""``bladevib points --serve`` in a real headless Chromium driven by Selenium: add a point, preview, save."""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from browser import headless_chrome, skip_module_without_browser

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "bags" / "demo"
skip_module_without_browser()
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


@pytest.fixture
def server(tmp_path):
    out = tmp_path / "points.yaml"
    proc = subprocess.Popen([sys.executable, "-m", "bladevib_ros.cli", "points", str(DEMO), "--serve", "--port", "0",
                             "--seconds", "1", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path)
    line = proc.stdout.readline().strip()
    if not line.startswith("points: http://127.0.0.1:"):
        proc.kill()
        pytest.fail(f"no address line: {line!r} {proc.stderr.read()}")
    yield line.split(" ", 1)[1], out
    proc.terminate()
    proc.wait(10)


@pytest.fixture
def browser():
    drv = headless_chrome(1900, 1000)
    yield drv
    drv.quit()


def _testid(drv, name):
    return drv.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')


def test_click_preview_save(server, browser, tmp_path):
    url, out = server
    browser.get(url)
    WebDriverWait(browser, 20).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")
    for name in ("frame", "points", "measure-axis", "reference-length", "preview", "save", "status"):
        assert _testid(browser, name).is_displayed(), name
    rows = lambda: browser.find_elements(By.CSS_SELECTOR, '[data-testid="points"] tbody tr')  # noqa: E731
    proposed = len(rows())
    assert proposed >= 3  # the proposal: blade points and fixed points
    frame = _testid(browser, "frame")
    # a click in the frame's empty upper right adds blade point P<n+1> there (image 1280x720 shown scaled)
    scale = frame.size["width"] / 1280
    ActionChains(browser).move_to_element_with_offset(frame, int((1000 - 640) * scale), int((150 - 360) * scale)).click().perform()
    assert len(rows()) == proposed + 1
    _testid(browser, "reference-length").send_keys("3500")
    _testid(browser, "preview").click()
    WebDriverWait(browser, 60).until(lambda d: "tracked" in _testid(d, "status").text or "error" in _testid(d, "status").get_attribute("class"))
    assert "tracked" in _testid(browser, "status").text
    _testid(browser, "save").click()
    WebDriverWait(browser, 20).until(lambda d: "saved" in _testid(d, "status").text or "error" in _testid(d, "status").get_attribute("class"))
    assert "saved" in _testid(browser, "status").text, _testid(browser, "status").text
    shot = tmp_path / "page.png"
    browser.save_screenshot(str(shot))
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] >= 1000
    assert float(img.std()) > 10  # not blank: the frame and the table are drawn
    doc = yaml.safe_load(out.read_text())
    assert doc["reference_length_mm"] == 3500
    assert len(doc["points"]) == proposed + 1
    new = doc["points"][-1]
    assert new["role"] == "blade" and abs(new["x"] - 1000) < 3 and abs(new["y"] - 150) < 3
    png = cv2.imread(str(out.with_name("points.png")))
    assert png.shape[:2] == (720, 1280)
    if os.environ.get("BLADEVIB_KEEP_SCREENSHOT"):  # docs/img/points_page.png is made this way
        shutil.copy(shot, os.environ["BLADEVIB_KEEP_SCREENSHOT"])
