"""report.html's plots: inline SVG from the data, min/max-decimated, every section of the report present."""
from __future__ import annotations

import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from bladevib_ros.report.svgplot import Axes, Trace, minmax_decimate, path_d


def test_minmax_decimation_keeps_every_extreme_and_bounds_the_points():
    rng = np.random.default_rng(3)
    t = np.arange(40_000) / 60.0
    y = np.sin(2 * np.pi * 1.6 * t) + 0.1 * rng.standard_normal(t.size)
    y[12_345] = 9.0  # one-sample spike
    y[30_001] = -7.0
    xd, yd = minmax_decimate(t, y, 900)
    assert len(xd) <= 1800 and np.all(np.diff(xd) >= 0)
    assert yd.max() == 9.0 and yd.min() == -7.0
    per = -(-t.size // 900)  # each run of consecutive samples keeps exactly its min and max
    runs = y[: per * (t.size // per)].reshape(-1, per)
    kept = np.sort(yd[: 2 * len(runs)].reshape(-1, 2), axis=1)
    assert np.array_equal(kept, np.column_stack([runs.min(1), runs.max(1)]))


def test_decimation_leaves_gaps_and_short_series():
    y = np.arange(10_000, dtype=float)
    y[2_000:4_000] = np.nan
    x, yd = minmax_decimate(np.arange(y.size), y, 100)
    assert np.isnan(yd[(x >= 2_100) & (x < 3_900)]).all() and np.isfinite(yd[x < 1_900]).all()
    assert path_d(x.astype(float), yd).count("M") == 2
    short = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(minmax_decimate(short, short, 100)[1], short)


def test_log_axis_drops_non_positive_values_and_is_valid_svg():
    f = np.linspace(0, 30, 400)
    p = np.exp(-f) * (f > 0)
    svg = Axes([Trace(f, p, label="P1")], "frequency [Hz]", "PSD", logy=True, vlines=[(2.5, "2.500 Hz")]).svg("psd")
    root = ET.fromstring(svg)
    assert root.tag.endswith("svg") and "nan" not in svg.lower() and "2.500 Hz" in svg
    d = [e.get("d") for e in root.iter() if e.tag.endswith("path")][0]
    assert len(re.findall(r"[ML]", d)) == 399  # f = 0 has no logarithm


def test_the_report_module_loads_no_plotting_library():
    code = "import sys, bladevib_ros.report.html; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.fixture(scope="module")
def report_html(tmp_path_factory):
    from bladevib_ros.pipeline import analyze_bag
    from bladevib_ros.report.html import write_report
    from bladevib_ros.sim import ensure_session

    res = analyze_bag(ensure_session("ideal", duration_s=8.0, fps=30.0))
    path = tmp_path_factory.mktemp("report") / "report.html"
    write_report(res, path)
    return res, path.read_text()


def test_report_has_every_plot_as_well_formed_svg(report_html):
    res, page = report_html
    svgs = re.findall(r"<svg.*?</svg>", page, flags=re.S)
    names = [ET.fromstring(s).get("aria-label") for s in svgs]
    expected = ["first rectified frame with the monitoring points", "UAV drift",
                *[f"{p} displacement" for p in res.blade_ids], "power spectral density", "frequency history",
                "mode shapes along the blade"]
    assert names[: len(expected)] == expected
    assert sum(n.startswith("mode ") and " Hz" in n for n in names) == len(res.modal["modes"]) > 0  # animated shapes
    for m in res.modal["modes"]:
        assert f"{m['frequency_hz']:.3f} Hz" in page
    time_history = svgs[2]
    n = len(res.t_s)
    assert len(re.findall(r"[ML]", time_history)) <= 3 * min(n, 2 * 1000)  # displacement, truth, raw: decimated
    assert "Telemetry" in page and "aperture problem" in page and "true ζ [%]" in page and "± 1σ [Hz]" in page


def test_a_long_record_is_drawn_with_a_bounded_number_of_points():
    t = np.arange(40_000) / 60.0
    svg = Axes([Trace(t, np.sin(t))], right=[Trace(t, np.cos(t))]).svg("long")
    assert len(re.findall(r"[ML]", svg)) <= 2 * 2 * 1000
