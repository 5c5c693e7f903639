"""report.html in a real headless Chromium: every plot is drawn, its traces span the plot, the frame is shown."""
import cv2
import numpy as np
import pytest
from browser import headless_chrome, skip_module_without_browser

skip_module_without_browser()
from selenium.webdriver.common.by import By  # noqa: E402


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from bladevib_ros.pipeline import analyze_bag
    from bladevib_ros.report.html import write_report
    from bladevib_ros.sim import ensure_session

    res = analyze_bag(ensure_session("ideal", duration_s=8.0, fps=30.0))
    path = tmp_path_factory.mktemp("report") / "report.html"
    write_report(res, path)
    drv = headless_chrome(1200, 900)
    drv.get(path.as_uri())
    yield res, drv
    drv.quit()


def test_every_plot_is_drawn_across_its_box(page):
    res, drv = page
    svgs = drv.find_elements(By.CSS_SELECTOR, "body > svg, [data-testid=time-histories] > svg")
    assert len(svgs) >= 5 + len(res.blade_ids)
    for svg in svgs:
        assert svg.size["width"] > 500 and svg.size["height"] > 100
        png = cv2.imdecode(np.frombuffer(svg.screenshot_as_png, np.uint8), cv2.IMREAD_COLOR)
        assert png.std() > 10, svg.get_attribute("aria-label")  # not a blank box
    # the traces of a time history run from the first to the last sample: across the box less its 4 % margins
    from bladevib_ros.report.svgplot import MARGIN_PX, WIDTH_PX

    box_px = WIDTH_PX - MARGIN_PX["left"] - MARGIN_PX["right"]
    widths = drv.execute_script(
        "return [...document.querySelectorAll('[data-testid=time-histories] path')].map(p => p.getBBox().width)")
    assert widths and min(widths) > 0.9 * box_px


def test_the_first_frame_and_the_animated_shapes_show_their_images(page):
    _, drv = page
    sizes = drv.execute_script("return [...document.querySelectorAll('svg image')].map(i => i.getBBox().width)")
    assert len(sizes) >= 2 and min(sizes) > 0
    assert drv.find_elements(By.CSS_SELECTOR, "[data-testid=modeshapes] animate")
