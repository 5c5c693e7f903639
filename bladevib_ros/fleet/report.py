"""The fleet's state as one document (fleet.json, interfaces §6) with its alarms.

:func:`fleet_document` turns the catalogue's report rows into turbines →
blades → inspections (newest result of each) and runs the comparisons of
:mod:`bladevib_ros.fleet.alarms`: every later inspection of a blade against
its first (the baseline), and each blade's latest inspection against its
sisters' latest ones of the same campaign (within ``CAMPAIGN_DAYS``), with
frequencies corrected for recorded temperature / azimuth first
(:mod:`bladevib_ros.fleet.conditions`). Alarms: the latest inspections'.
"""
from __future__ import annotations

import datetime as dt
import json
import os
from itertools import groupby
from pathlib import Path

from bladevib_ros.fleet import alarms as al
from bladevib_ros.fleet import conditions as cond

CAMPAIGN_DAYS = 60


def _mode(row: tuple) -> dict:
    f, f_std, zeta, zeta_std, flags = row[12:17]
    return {"frequency_hz": f, "frequency_std_hz": f_std, "damping_ratio": zeta, "damping_std": zeta_std,
            "flags": [] if flags == "[]" else json.loads(flags)}


def _inspection(rows: list[tuple], up: str) -> dict:
    """One inspection's entry; ``up`` leads from the report folder to ``/`` (links stay relative)."""
    _, _, ins_id, date, bag, version, result_dir, status, error, temperature_c, azimuth_deg = rows[0][:11]
    report = up + result_dir.lstrip("/") + "/report.html" if result_dir and status == "ok" else None
    modes = [_mode(r) for r in rows if r[11] is not None]
    return {"id": ins_id, "date": date, "bag": bag, "version": version, "status": status or "pending",
            "error": error, "report": report, "temperature_c": temperature_c, "blade_azimuth_deg": azimuth_deg,
            "modes": modes}


def _estimates(ins: dict) -> list[al.ModeEstimate]:
    return [al.ModeEstimate.from_modal(m) for m in ins["modes"]]


def _comparisons(cs: list[al.Comparison]) -> list[dict]:
    return [{"mode": c.mode, "frequency_hz": c.frequency_hz, "measured_hz": c.measured_hz,
             "reference_hz": c.reference_hz, "change_pct": round(c.change_pct, 4), "sigma": round(c.sigma, 3),
             "alarm": c.alarming(), **al.raw_fields(c)} for c in cs]


def _baseline(turbine: str, blade: dict, alarms: list[al.Alarm]) -> list[cond.ConditionFit]:
    """Every later inspection against the first; the blade's condition fits (over all but its latest)."""
    analysed = [(i, _estimates(i)) for i in blade["inspections"] if i["modes"]]
    if not analysed:
        return []
    base, base_modes = analysed[0]
    x_base, x_latest = cond.conditions_of(base), cond.conditions_of(analysed[-1][0])
    # the latest inspection is the one judged: its own frequencies stay out of the fit
    fits = cond.fit_blade([(m, cond.conditions_of(i)) for i, m in analysed[:-1]], sorted(x_latest))
    blade["baseline"] = {"date": base["date"], "inspection": base["id"]}
    if fits:
        blade["conditions"] = [f.to_dict() for f in fits]
    comparisons = []
    for ins, mine in analysed[1:]:
        if fits:
            mine = cond.correct_modes(mine, fits, cond.conditions_of(ins), x_base)
        comparisons = al.baseline_comparisons(mine, base_modes)
        ins["baseline"] = _comparisons(comparisons)
    latest = analysed[-1][0]
    for c in al.alarms_of(comparisons):  # the latest inspection's, when there is a later one
        alarms.append(al.Alarm(turbine, blade["id"], "baseline", c, latest["date"], latest["report"],
                               f"baseline of {base['date']}"))
    return fits


def _sisters(turbine: dict, fits: dict[str, list[cond.ConditionFit]], alarms: list[al.Alarm]) -> None:
    latest = {b["id"]: next((i for i in reversed(b["inspections"]) if i["modes"]), None) for b in turbine["blades"]}
    latest = {b: i for b, i in latest.items() if i is not None}
    if len(latest) < 2:
        return
    newest = max(dt.date.fromisoformat(i["date"]) for i in latest.values())
    campaign = {b: i for b, i in latest.items()
                if (newest - dt.date.fromisoformat(i["date"])).days <= CAMPAIGN_DAYS}
    x = {b: cond.conditions_of(i) for b, i in campaign.items()}
    # every blade at the campaign's mean conditions (of those all its blades recorded)
    shared = set.intersection(*(set(v) for v in x.values())) if x else set()
    x_ref = {n: sum(v[n] for v in x.values()) / len(x) for n in shared}
    by_blade = al.sister_comparisons({b: cond.correct_modes(_estimates(i), fits.get(b, []), x[b], x_ref)
                                      for b, i in campaign.items()})
    for blade in turbine["blades"]:
        cs = by_blade.get(blade["id"])
        if cs is None:
            continue
        ins = campaign[blade["id"]]
        blade["sister"] = {"date": ins["date"], "inspection": ins["id"], "comparisons": _comparisons(cs)}
        others = ", ".join(sorted(set(campaign) - {blade["id"]}))
        for c in al.alarms_of(cs):
            alarms.append(al.Alarm(turbine["id"], blade["id"], "sister", c, ins["date"], ins["report"],
                                   f"sisters {others}"))


def fleet_document(rows, out_dir: Path) -> dict:
    """fleet.json from :meth:`Catalogue.report_rows` (rows in turbine, blade, date order).

    Links to the inspections' reports are relative to ``out_dir`` (absolute result folders).
    """
    turbines, alarms = [], []
    up = os.path.relpath("/", Path(out_dir).resolve()).rstrip("/") + "/"
    for turbine, t_rows in groupby(rows, key=lambda r: r[0]):
        t = {"id": turbine, "blades": []}
        fits = {}
        for blade, b_rows in groupby(t_rows, key=lambda r: r[1]):
            b = {"id": blade, "inspections": [_inspection(list(i_rows), up)
                                               for _, i_rows in groupby(b_rows, key=lambda r: r[2])]}
            fits[blade] = _baseline(turbine, b, alarms)
            t["blades"].append(b)
        _sisters(t, fits, alarms)
        turbines.append(t)
    alarms.sort(key=lambda a: -abs(a.comparison.sigma))
    n_ins = sum(len(b["inspections"]) for t in turbines for b in t["blades"])
    summary = {"turbines": len(turbines), "blades": sum(len(t["blades"]) for t in turbines), "inspections": n_ins,
               "analysed": sum(1 for t in turbines for b in t["blades"] for i in b["inspections"] if i["status"] == "ok"),
               "failed": sum(1 for t in turbines for b in t["blades"] for i in b["inspections"] if i["status"] == "failed"),
               "alarms": len(alarms),
               "criteria": {"sigma": al.Z_ALARM, "min_change_pct": al.MIN_CHANGE_PCT,
                            "default_rel_std": al.DEFAULT_REL_STD, "campaign_days": CAMPAIGN_DAYS,
                            "condition_min_spread": cond.MIN_SPREAD, "condition_min_dof": cond.MIN_DOF}}
    return {"summary": summary, "alarms": [a.to_dict() for a in alarms], "turbines": turbines}
