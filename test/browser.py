"""Headless Debian Chromium, driven by Selenium, for the page tests (scripts/browser.sh installs it)."""
import shutil

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
NO_BROWSER = "no chromium + chromedriver: scripts/browser.sh installs Debian's (needs root and apt)"
NO_SELENIUM = "selenium is not installed (requirements.txt)"


def skip_module_without_browser():
    """Skips the calling test module (at import) when selenium or the browser is missing."""
    pytest.importorskip("selenium.webdriver", reason=NO_SELENIUM)
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip(NO_BROWSER, allow_module_level=True)


def headless_chrome(width: int, height: int):
    """A Chrome WebDriver on Debian's Chromium with a ``width`` x ``height`` window; the test quits it."""
    webdriver = pytest.importorskip("selenium.webdriver", reason=NO_SELENIUM)
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip(NO_BROWSER)
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={width},{height}"):
        opts.add_argument(arg)
    return webdriver.Chrome(options=opts, service=webdriver.ChromeService(executable_path=CHROMEDRIVER))
