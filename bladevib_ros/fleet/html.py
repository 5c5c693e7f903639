"""fleet.html: the fleet document as one self-contained page (no script, no network).

Summary and alarms first; then per turbine its blades side by side (latest
frequencies ± σ, sister comparison in σ); per blade its history, folded
(``<details>``; a turbine is open when it is in alarm) so that a fleet of thousands of inspections stays readable.
"""
from __future__ import annotations

from html import escape
from pathlib import Path

STYLE = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222;max-width:1200px}
table{border-collapse:collapse;margin:.4em 0}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.alarm{background:#fde2e1}.ok{color:#2a7a2a}
.bad{color:#b00020;font-weight:600}details{margin:.3em 0 .3em 1em}summary{cursor:pointer}
.turbine{border-top:1px solid #888;margin:.6em 0 0 0;padding-top:.3em}.muted{color:#777}svg{vertical-align:middle}
"""


def _f(x, fmt: str = "{:.3f}") -> str:
    return "" if x is None else fmt.format(x)


def _link(report: str | None, text: str) -> str:
    return f'<a href="{escape(report)}">{escape(text)}</a>' if report else escape(text)


def _raw(c: dict) -> str:
    """A corrected comparison's measured change, for a cell."""
    if "raw" not in c:
        return ""
    names = ", ".join(n.replace("_c", "").replace("cos_", "") for n in c["corrected_for"])
    return f"{c['raw']['change_pct']:+.2f} % · {c['raw']['sigma']:+.1f} σ <span class=muted>({escape(names)})</span>"


def _alarms(doc: dict) -> str:
    if not doc["alarms"]:
        return '<p class="ok">No alarm.</p>'
    head = "<tr><th class=l>turbine</th><th class=l>blade</th><th>mode</th><th>f (Hz)</th><th>reference (Hz)</th>" \
           "<th>change %</th><th>σ</th><th class=l>as measured, before correction</th><th class=l>kind</th>" \
           "<th class=l>against</th><th class=l>report</th></tr>"
    rows = "".join(
        f"<tr class=alarm><td class=l>{escape(a['turbine'])}</td><td class=l>{escape(a['blade'])}</td><td>{a['mode']}</td>"
        f"<td>{a['frequency_hz']:.3f}</td><td>{a['reference_hz']:.3f}</td><td>{a['change_pct']:+.2f}</td>"
        f"<td>{a['sigma']:+.1f}</td><td class=l>{_raw(a)}</td><td class=l>{a['kind']}</td>"
        f"<td class=l>{escape(a['reference'])}</td><td class=l>{_link(a['report'], a['date'])}</td></tr>"
        for a in doc["alarms"])
    return f"<table>{head}{rows}</table>"


def _latest(blade: dict) -> dict | None:
    return next((i for i in reversed(blade["inspections"]) if i["modes"]), None)


def _rows_by_mode(blade: dict, latest: dict | None) -> dict[int, tuple[dict, dict | None]]:
    """Mode number → (mode, sister comparison): numbered as the sister comparison numbers them
    (the same physical mode on every blade), by position when the blade has no sister."""
    if not latest:
        return {}
    comps = blade.get("sister", {}).get("comparisons", [])
    if not comps:
        return {k + 1: (m, None) for k, m in enumerate(latest["modes"])}
    by_f = {m["frequency_hz"]: m for m in latest["modes"]}
    return {c["mode"]: (by_f[c["measured_hz"]], c) for c in comps if c["measured_hz"] in by_f}


def _cell(entry: tuple[dict, dict | None] | None) -> str:
    if entry is None:
        return "<td></td>"
    m, c = entry
    z = f"<br><span class=muted>{c['change_pct']:+.2f} % · {c['sigma']:+.1f} σ</span>" if c else ""
    flags = f" <span class=muted>[{', '.join(m['flags'])}]</span>" if m["flags"] else ""
    cls = " class=alarm" if c and c["alarm"] else ""
    return f"<td{cls}>{m['frequency_hz']:.3f} ± {_f(m['frequency_std_hz'])}{flags}{z}</td>"


def _turbine(t: dict, alarmed: set[str]) -> str:
    blades = t["blades"]
    latest = [_latest(b) for b in blades]
    rows_of = [_rows_by_mode(b, i) for b, i in zip(blades, latest)]
    head = "<tr><th class=l>mode</th>" + "".join(
        f"<th>{escape(b['id'])}<br><span class=muted>{_link(i['report'], i['date']) if i else 'no modes'}</span></th>"
        for b, i in zip(blades, latest)) + "</tr>"
    numbers = sorted({n for r in rows_of for n in r})
    rows = "".join(f"<tr><td class=l>{n}</td>{''.join(_cell(r.get(n)) for r in rows_of)}</tr>" for n in numbers)
    history = "".join(_history(b) for b in blades)
    dates = [i["date"] for i in latest if i]
    state = f'<span class=bad>alarm on blade {", ".join(sorted(alarmed))}</span>' if alarmed else "no alarm"
    return (f'<details class=turbine{" open" if alarmed else ""}><summary><b>{escape(t["id"])}</b>: '
            f'{len(blades)} blades, latest {max(dates) if dates else "–"}, {state}</summary>'
            f'<p class=muted>latest inspection of each blade; below each frequency: change against the nearer '
            f'sister in % and in σ</p><table>{head}{rows}</table>{history}</details>')


def _spark(values: list[float]) -> str:
    """An inline SVG line of the first mode's frequency over the inspections."""
    if len(values) < 2:
        return ""
    lo, hi = min(values), max(values)
    span = max(hi - lo, 0.01 * hi)  # at least 1 % tall: the noise of a steady blade stays flat
    pts = " ".join(f"{4 + 112 * k / (len(values) - 1):.1f},{18 - 14 * (v - lo) / span:.1f}" for k, v in enumerate(values))
    return (f'<svg width=120 height=22 role=img aria-label="first mode over time"><polyline points="{pts}" '
            f'fill=none stroke="#3465a4" stroke-width=1.5 /></svg>')


def _history(blade: dict) -> str:
    ins = blade["inspections"]
    first = [i["modes"][0]["frequency_hz"] for i in ins if i["modes"]]
    head = "<tr><th class=l>date</th><th class=l>conditions</th><th class=l>status</th><th class=l>modes (Hz ± σ)</th><th class=l>against baseline</th><th class=l>version</th></tr>"
    rows = []
    for i in reversed(ins):
        modes = ", ".join(f"{m['frequency_hz']:.3f} ± {_f(m['frequency_std_hz'])}" for m in i["modes"])
        base = ", ".join(f"{'<b>' * c['alarm']}{c['mode']}: {c['change_pct']:+.2f} % ({c['sigma']:+.1f} σ){'</b>' * c['alarm']}"
                         + (f" <span class=muted>[raw {c['raw']['change_pct']:+.2f} %]</span>" if "raw" in c else "")
                         for c in i.get("baseline", []))
        conditions = " · ".join(f"{v:g} {unit}" for v, unit in ((i.get("temperature_c"), "°C"),
                                                                  (i.get("blade_azimuth_deg"), "° azimuth"))
                                if v is not None)
        status = i["status"] if i["status"] != "failed" else f'<span class=bad>failed</span>: {escape(i["error"] or "")}'
        rows.append(f"<tr><td class=l>{_link(i['report'], i['date'])}</td><td class=l>{conditions}</td>"
                    f"<td class=l>{status}</td>"
                    f"<td class=l>{modes}</td><td class=l>{base or ('baseline' if i['modes'] else '')}</td>"
                    f"<td class=l>{escape(i['version'] or '')}</td></tr>")
    rng = f", mode 1 {min(first):.3f}–{max(first):.3f} Hz" if first else ""
    return (f"<details><summary>blade {escape(blade['id'])}: {len(ins)} inspections{rng} {_spark(first)}</summary>"
            f"<table>{head}{''.join(rows)}</table></details>")


def write_fleet_html(doc: dict, path: Path) -> None:
    s = doc["summary"]
    crit = s["criteria"]
    summary = (f"<p>{s['turbines']} turbines, {s['blades']} blades, {s['inspections']} inspections "
               f"({s['analysed']} analysed, {s['failed']} failed). <b>{s['alarms']} alarms</b>: a frequency "
               f"≥ {crit['sigma']:g} σ and ≥ {crit['min_change_pct']:g} % away from its sisters' or its baseline "
               f"(σ: the identified frequency_std_hz, {100 * crit['default_rel_std']:g} % of f where none). Where "
               "inspections record the temperature or the blade's azimuth, frequencies are compared as at the "
               "reference's conditions, by each blade's linear fit over its earlier inspections; the change as "
               "measured is shown beside.</p>")
    alarmed: dict[str, set[str]] = {}
    for a in doc["alarms"]:
        alarmed.setdefault(a["turbine"], set()).add(a["blade"])
    body = "".join(_turbine(t, alarmed.get(t["id"], set())) for t in doc["turbines"])
    path.write_text(f"<!doctype html><html><head><meta charset=utf-8><title>bladevib fleet</title><style>{STYLE}</style>"
                    f"</head><body><h1>Fleet</h1>{summary}<h2>Alarms</h2>{_alarms(doc)}{body}</body></html>\n")
