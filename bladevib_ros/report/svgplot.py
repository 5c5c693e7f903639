"""Plots as inline SVG text, drawn straight from the data (no plotting library).

A trace longer than the plot is wide is reduced by min/max decimation: per
pixel column the smallest and the largest sample, in their time order, so
every peak a screen could show survives (:func:`minmax_decimate`). A heat map
(the spectrogram) is one small PNG of its cells, stretched under the axes.
"""
from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
WIDTH_PX = 1000  # drawing width on the page; the decimation's column count follows the plot box
MARGIN_PX = {"left": 78, "right": 70, "top": 12, "bottom": 40}
FONT_PX = 12


@dataclass(frozen=True)
class Trace:
    """One line of a plot; ``marker_px`` > 0 draws a dot at every sample (for a few samples only)."""
    x: np.ndarray
    y: np.ndarray
    colour: str = PALETTE[0]
    width_px: float = 1.0
    label: str | None = None
    opacity: float = 1.0
    marker_px: float = 0.0


@dataclass
class Axes:
    """A plot box: data ranges, scales and what is drawn in it, rendered by :meth:`svg`."""
    traces: list[Trace]
    xlabel: str = ""
    ylabel: str = ""
    height_px: int = 260
    logy: bool = False
    xlim: tuple[float, float] | None = None
    ylim: tuple[float, float] | None = None
    right: list[Trace] = field(default_factory=list)  # traces on a second y axis, at the right
    right_label: str = ""
    xticks: list[tuple[float, str]] | None = None  # categorical ticks instead of numbers
    vlines: list[tuple[float, str]] = field(default_factory=list)  # dashed vertical lines with a label
    hline: float | None = None
    image: str | None = None  # an <image> href covering the box (a heat map)
    legend: bool = True

    def svg(self, aria: str) -> str:
        """The ``<svg>`` element (``aria``: its accessible name)."""
        box = _Box(WIDTH_PX, self.height_px)
        xlim = self.xlim or _finite_range([t.x for t in self.traces + self.right])
        ylim = self.ylim or _finite_range([t.y for t in self.traces], log=self.logy)
        sx, sy = _Scale(xlim, box.x0, box.x1), _Scale(ylim, box.y1, box.y0, self.logy)
        parts = [f'<svg viewBox="0 0 {WIDTH_PX} {self.height_px}" width="100%" role="img" '
                 f'aria-label="{html.escape(aria)}" xmlns="http://www.w3.org/2000/svg" '
                 f'font-family="system-ui,sans-serif" font-size="{FONT_PX}">',
                 f'<defs><clipPath id="{box.clip_id}"><rect x="{box.x0}" y="{box.y0}" width="{box.x1 - box.x0}" '
                 f'height="{box.y1 - box.y0}"/></clipPath></defs>']
        if self.image:
            parts.append(f'<image href="{self.image}" x="{box.x0}" y="{box.y0}" width="{box.x1 - box.x0}" '
                         f'height="{box.y1 - box.y0}" preserveAspectRatio="none" style="image-rendering:pixelated"/>')
        xt = self.xticks or [(v, _tick_label(v)) for v in _ticks(xlim)]
        grid = "none" if self.image else "#e4e4e4"  # no grid over a heat map
        parts += _grid_and_labels(box, sx, sy, xt, _yticks(ylim, self.logy), self.xlabel, self.ylabel, grid)
        if self.right:
            rlim = _finite_range([t.y for t in self.right])
            sr = _Scale(rlim, box.y1, box.y0)
            parts += _right_axis(box, sr, _ticks(rlim), self.right_label)
            parts += [_trace_svg(t, sx, sr, box) for t in self.right]
        if self.hline is not None:
            y = sy(self.hline)
            parts.append(f'<line x1="{box.x0}" x2="{box.x1}" y1="{y:.1f}" y2="{y:.1f}" stroke="#000" stroke-width="0.6"/>')
        parts += [_trace_svg(t, sx, sy, box) for t in self.traces]
        for x, label in self.vlines:
            px = sx(x)
            parts.append(f'<line x1="{px:.1f}" x2="{px:.1f}" y1="{box.y0}" y2="{box.y1}" stroke="#000" '
                         f'stroke-width="0.8" stroke-dasharray="5 3"/><text transform="translate({px - 4:.1f},'
                         f'{box.y0 + 4}) rotate(-90)" text-anchor="end" font-size="11">{html.escape(label)}</text>')
        if self.legend:
            parts.append(_legend(box, [t for t in self.traces + self.right if t.label]))
        parts.append(f'<rect x="{box.x0}" y="{box.y0}" width="{box.x1 - box.x0}" height="{box.y1 - box.y0}" '
                     'fill="none" stroke="#444" stroke-width="0.8"/></svg>')
        return "".join(parts)


def minmax_decimate(x: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``2 * columns`` samples of (x, y) that draw the same picture at ``columns`` pixels.

    The samples are cut into ``columns`` runs of consecutive samples; each run
    keeps its minimum and maximum in time order, so no extreme is lost (a
    line through every sample of a run spans exactly [min, max] at that
    column). A run without a finite sample stays a NaN gap. Series no longer
    than ``2 * columns`` are returned as they are.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(y)
    if n <= 2 * columns:
        return x, y
    per = math.ceil(n / columns)
    rows = math.ceil(n / per)
    yp = np.full(rows * per, np.nan)
    yp[:n] = y
    yp = yp.reshape(rows, per)
    finite = np.isfinite(yp)
    lo = np.where(finite, yp, np.inf).argmin(axis=1)
    hi = np.where(finite, yp, -np.inf).argmax(axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    idx = (np.arange(rows) * per)[:, None] + np.column_stack([first, second])
    idx = np.minimum(idx, n - 1).ravel()
    keep_y = y[idx]
    keep_y[~np.repeat(finite.any(axis=1), 2)] = np.nan
    return x[idx], keep_y


def path_d(px: np.ndarray, py: np.ndarray) -> str:
    """SVG path data through the finite points, broken at every NaN (a gap in the data stays a gap)."""
    ok = np.isfinite(px) & np.isfinite(py)
    if not ok.any():
        return ""
    starts = ok & ~np.concatenate([[False], ok[:-1]])
    cmd = np.where(starts, "M", "L")[ok]
    return "".join(f"{c}{a:.1f} {b:.1f}" for c, a, b in zip(cmd, px[ok], py[ok]))


def heatmap_png(values: np.ndarray) -> str:
    """A data: URL of ``values`` (rows bottom to top) coloured with viridis from its min to its max."""
    v = np.asarray(values, float)
    lo, hi = np.nanmin(v), np.nanmax(v)
    grey = np.uint8(np.clip(255 * (v - lo) / (hi - lo if hi > lo else 1.0), 0, 255))
    ok, png = cv2.imencode(".png", cv2.applyColorMap(grey[::-1], cv2.COLORMAP_VIRIDIS))
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode() if ok else ""


class _Box:
    """The plot area inside the margins of a ``width x height`` drawing."""
    _count = 0

    def __init__(self, width: int, height: int):
        self.x0, self.x1 = MARGIN_PX["left"], width - MARGIN_PX["right"]
        self.y0, self.y1 = MARGIN_PX["top"], height - MARGIN_PX["bottom"]
        _Box._count += 1  # a page holds many plots: their clip paths need distinct ids
        self.clip_id = f"plotbox{_Box._count}"


class _Scale:
    """Data -> pixel, linear or log10 (values <= 0 on a log scale become NaN)."""

    def __init__(self, lim: tuple[float, float], p0: float, p1: float, log: bool = False):
        self.log = log
        a, b = (math.log10(v) for v in lim) if log else lim
        self.a, self.k, self.p0 = a, (p1 - p0) / (b - a if b > a else 1.0), p0

    def __call__(self, v):
        v = np.asarray(v, float)
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.where(v > 0, np.log10(np.where(v > 0, v, 1.0)), np.nan)
        return self.p0 + (v - self.a) * self.k


def _finite_range(arrays, log: bool = False) -> tuple[float, float]:
    vals = np.concatenate([np.asarray(a, float).ravel() for a in arrays]) if arrays else np.array([])
    vals = vals[np.isfinite(vals) & ((vals > 0) if log else True)]
    if not len(vals):
        return (1.0, 10.0) if log else (0.0, 1.0)
    lo, hi = float(vals.min()), float(vals.max())
    if log:
        return (lo, hi) if hi > lo else (lo / 10, hi * 10)
    pad = 0.04 * (hi - lo) if hi > lo else max(abs(lo), 1.0) * 0.5
    return lo - pad, hi + pad


def _ticks(lim: tuple[float, float], target: int = 6) -> list[float]:
    """Round values (1, 2, 5 x 10^k apart) inside ``lim``."""
    lo, hi = lim
    raw = (hi - lo) / target if hi > lo else 1.0
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step)
    return [k * step for k in range(first, math.floor(hi / step) + 1)]


def _yticks(lim: tuple[float, float], log: bool) -> list[tuple[float, str]]:
    if not log:
        return [(v, _tick_label(v)) for v in _ticks(lim)]
    k0, k1 = math.ceil(math.log10(lim[0]) - 1e-9), math.floor(math.log10(lim[1]) + 1e-9)
    every = max(1, math.ceil((k1 - k0 + 1) / 8))
    return [(10.0 ** k, f"1e{k}") for k in range(k0, k1 + 1, every)]


def _tick_label(v: float) -> str:
    return f"{0.0 if abs(v) < 1e-12 else v:.6g}"


def _grid_and_labels(box: _Box, sx: _Scale, sy: _Scale, xticks, yticks, xlabel: str, ylabel: str,
                     grid: str) -> list[str]:
    out = []
    for v, label in xticks:
        px = float(sx(v))
        out.append(f'<line x1="{px:.1f}" x2="{px:.1f}" y1="{box.y0}" y2="{box.y1}" stroke="{grid}"/>'
                   f'<text x="{px:.1f}" y="{box.y1 + 15}" text-anchor="middle">{html.escape(label)}</text>')
    for v, label in yticks:
        py = float(sy(v))
        out.append(f'<line x1="{box.x0}" x2="{box.x1}" y1="{py:.1f}" y2="{py:.1f}" stroke="{grid}"/>'
                   f'<text x="{box.x0 - 5}" y="{py + 4:.1f}" text-anchor="end">{html.escape(label)}</text>')
    mid = (box.y0 + box.y1) / 2
    out.append(f'<text x="{(box.x0 + box.x1) / 2}" y="{box.y1 + 33}" text-anchor="middle">{html.escape(xlabel)}</text>'
               f'<text transform="translate(16,{mid}) rotate(-90)" text-anchor="middle">{html.escape(ylabel)}</text>')
    return out


def _right_axis(box: _Box, sr: _Scale, ticks: list[float], label: str) -> list[str]:
    out = [f'<text x="{box.x1 + 5}" y="{float(sr(v)) + 4:.1f}" fill="#777">{_tick_label(v)}</text>' for v in ticks]
    mid = (box.y0 + box.y1) / 2
    out.append(f'<text transform="translate({box.x1 + 60},{mid}) rotate(-90)" text-anchor="middle" fill="#777">'
               f"{html.escape(label)}</text>")
    return out


def _trace_svg(t: Trace, sx: _Scale, sy: _Scale, box: _Box) -> str:
    x, y = minmax_decimate(t.x, t.y, box.x1 - box.x0) if not t.marker_px else (t.x, t.y)
    px, py = sx(x), sy(y)
    opacity = f' stroke-opacity="{t.opacity}"' if t.opacity < 1 else ""
    line = (f'<path d="{path_d(px, py)}" fill="none" stroke="{t.colour}" stroke-width="{t.width_px}"{opacity} '
            f'stroke-linejoin="round" clip-path="url(#{box.clip_id})"/>') if t.width_px > 0 else ""
    dots = "".join(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="{t.marker_px}" fill="{t.colour}"/>'
                   for a, b in zip(px, py) if np.isfinite(a) and np.isfinite(b)) if t.marker_px else ""
    return line + dots


def _legend(box: _Box, traces: list[Trace]) -> str:
    if not traces:
        return ""
    out, x = [], box.x1 - 8
    for t in reversed(traces):  # right-aligned, first trace leftmost
        w = 34 + 7.5 * len(t.label)
        x -= w
        out.append(f'<line x1="{x}" x2="{x + 20}" y1="{box.y0 + 12}" y2="{box.y0 + 12}" stroke="{t.colour}" '
                   f'stroke-width="2"/><text x="{x + 24}" y="{box.y0 + 16}">{html.escape(t.label)}</text>')
    return (f'<g><rect x="{x - 6}" y="{box.y0 + 3}" width="{box.x1 - x - 2}" height="18" fill="#fff" '
            'fill-opacity="0.8"/>' + "".join(out) + "</g>")
