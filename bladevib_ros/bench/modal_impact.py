"""Impacts with a weak, fast-dying mode: detections and false alarms of the leading-window search.

Simulated by sim/modal_records.py (``free_free_beam``, ``impact_record``) in the LADISK beam's
layout: m points, 696 / 1898 / 3668 Hz, ζ 0.47 / 0.30 / 0.20 %, 15 kHz, 0.25 s, white noise
1.5e-4 per channel (30 % of its power common to all), identified by ``core.modal.identify``
(as ``bladevib modal``). The third mode's initial amplitude is swept; at 0 it is absent and
every mode reported near it is a false alarm.
"""
from __future__ import annotations

from bladevib_ros.sim.modal_records import free_free_beam, impact_record

FS_HZ, DURATION_S, NOISE_STD = 15000.0, 0.25, 1.5e-4
FREQ_HZ, DAMPING = (696.0, 1898.0, 3668.0), (0.0047, 0.003, 0.002)
AMPLITUDES = (1.2e-3, 5e-4)  # modes 1 and 2
THIRD = (0.0, 3e-5, 5e-5, 1e-4)  # mode 3, swept


def bench_impact(trials: int, summary: dict) -> str:
    from bladevib_ros.core.modal import identify

    rows = []
    for m in (15, 5):
        truth = free_free_beam(m, FREQ_HZ, DAMPING)
        for a3 in THIRD:
            found, errors, false_leading, other = 0, [], 0, 0
            for s in range(trials):
                t, Y = impact_record(truth, [*AMPLITUDES, a3], FS_HZ, DURATION_S, NOISE_STD, 900 + s, common_fraction=0.3)
                res = identify(t, Y, truth.channels)
                for md in res.modes:
                    true = [f for f in FREQ_HZ[:2 + (a3 > 0)] if abs(md.frequency_hz / f - 1) <= 0.01]
                    if true and true[0] == FREQ_HZ[2]:
                        found += 1
                        errors.append(abs(md.frequency_hz / FREQ_HZ[2] - 1))
                    elif not true and "leading_window" in md.flags:
                        false_leading += 1
                    elif not true:
                        other += 1
            summary.setdefault("impact", []).append((m, a3, found, trials, false_leading))
            worst = f"{100 * max(errors):.3f}" if errors else "—"
            rows.append(f"| {m} | {a3:g} | {found}/{trials if a3 else 0} | {worst} | {false_leading} | {other} |")
    return ("### Impacts with a weak, fast-dying mode (synthetic), `identify`\n\n"
            "bladevib_ros/bench/modal_impact.py: a free–free beam in the LADISK beam's layout (696 / 1898 / 3668 Hz, "
            f"ζ 0.47 / 0.30 / 0.20 %, 15 kHz, 0.25 s), white noise {NOISE_STD:g} per channel (30 % common), modes 1 "
            f"and 2 at {AMPLITUDES[0]:g} and {AMPLITUDES[1]:g}, the third at the amplitude given (0: absent). "
            f"{trials} records per row. `found`: a mode within 1 % of 3668 Hz; `false leading`: modes flagged "
            "`leading_window` that match no true mode (the leading-window search's false alarms, target ≤ 1 % of "
            "records); `other spurious`: the rest of the pipeline's unmatched modes.\n\n"
            "| channels | third mode amplitude | found | worst |error| (%) | false leading | other spurious |\n"
            "|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")
