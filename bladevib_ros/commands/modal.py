"""``bladevib modal SIGNALS.csv``: modal identification of any channels (interfaces §4).

Header ``t,<channel>,...`` (seconds, sampling may be irregular, empty cells
missing). Identifies the whole record; with ``--window`` also every window
(hop ``--hop``), tracks the modes across windows and uses their spread as
uncertainty; without, a long record's four segments (core/modal.py ``segment_spread``). ``--axis x`` keeps only ``<id>_dx_mm`` columns of a
displacement.csv and keys the shapes by point id, as ``bladevib analyze`` does.
"""
from __future__ import annotations

import re

import numpy as np

from bladevib_ros.core.modal import ModalParams, identify_record
from bladevib_ros.errors import InputError
from bladevib_ros.io.modal_json import read_modal_json, write_modal_json
from bladevib_ros.io.tables import read_table


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(f"--exclude-hz: expected comma-separated numbers, got {text!r}") from None


def configure(parser) -> None:
    parser.add_argument("signals", help="CSV with header t,<channel>,... (empty cells = missing)")
    parser.add_argument("--window", type=float, default=0.0, help="window length in s for per-window results (0: whole record, its segments' spread as uncertainty)")
    parser.add_argument("--hop", type=float, default=0.0, help="hop between windows in s (default: the window length)")
    parser.add_argument("--out", default="modal.json", help="modal.json to write")
    parser.add_argument("--baseline", default="", help="a previous inspection's modal.json to compare with")
    parser.add_argument("--alarm-shift-pct", type=float, default=3.0, help="frequency shift vs baseline that raises the alarm")
    parser.add_argument("--exclude-hz", default="", help="non-structural frequencies to reject, e.g. rotor 1P,3P: 0.25,0.75")
    parser.add_argument("--band", type=float, nargs=2, metavar=("FMIN", "FMAX"), default=None,
                        help="analysis band in Hz (default: from the record: >= 10 cycles of FMIN, FMAX from the spectra)")
    parser.add_argument("--axis", choices=["x", "y"], default=None,
                        help="displacement.csv: use only <id>_d<axis>_mm columns, shapes keyed by point id")


def select_channels(columns: list[str], values: np.ndarray, axis: str | None) -> tuple[list[str], np.ndarray]:
    if axis is None:
        return columns, values
    pat = re.compile(rf"^(.+)_d{axis}_mm$")
    idx = [i for i, c in enumerate(columns) if pat.match(c)]
    if not idx:
        raise InputError(f"--axis {axis}: no column named <id>_d{axis}_mm")
    return [pat.match(columns[i]).group(1) for i in idx], values[:, idx]


def run(args) -> int:
    table = read_table(args.signals)
    channels, Y = select_channels(table.columns, table.values, args.axis)
    if not channels:
        raise InputError(f"{args.signals}: no channels besides t")
    if args.window < 0 or args.hop < 0:
        raise InputError("--window and --hop must be positive")
    fmin, fmax = args.band or (0.0, 0.0)
    if args.band and not 0 <= fmin < fmax < np.inf:
        raise InputError(f"--band {fmin:g} {fmax:g}: needs 0 <= FMIN < FMAX")
    params = ModalParams(freq_min_hz=fmin, freq_max_hz=fmax or None, exclude_hz=_floats(args.exclude_hz),
                         alarm_shift_pct=args.alarm_shift_pct)
    baseline = read_modal_json(args.baseline) if args.baseline else None
    ident = identify_record(table.t_s, Y, channels, params, args.window, args.hop, baseline)
    result = ident.result
    if ident.n_failed_windows:
        print(f"bladevib modal: {ident.n_failed_windows} windows not analysed: {'; '.join(ident.window_errors)}")
    write_modal_json(args.out, result)
    rep = result.sampling
    print(f"bladevib modal: {len(channels)} channels, {rep.n_input} samples at {rep.fs_hz:.3f} Hz, "
          f"{rep.n_dropped_frames} dropped frames, jitter {rep.jitter_rms_s * 1e3:.2f} ms RMS, "
          f"{100 * rep.missing_fraction:.1f} % missing; excitation {result.excitation}")
    for w in result.warnings:
        print(f"  warning: {w}")
    for e in result.excluded_channels:
        print(f"  channel {e['channel']} left out: {e['reason']}")
    for md in result.modes:
        extra = f", {md.baseline['shift_pct']:+.2f} % vs baseline" if md.baseline else ""
        extra += f", false-alarm probability {md.false_alarm:.2g}" if md.false_alarm is not None else ""
        flags = f"  [{', '.join(md.flags)}]" if md.flags else ""
        print(f"  {md.frequency_hz:9.4f} Hz ± {md.frequency_std_hz:.2g}  zeta {100 * md.damping_ratio:6.3f} % "
              f"± {100 * md.damping_std:.2g}  SNR {md.snr_db:5.1f} dB{flags}{extra}")
    for rj in result.rejected:
        print(f"  rejected {rj['frequency_hz']:.4f} Hz: {rj['reason']}")
    if result.alarm:
        print(f"  ALARM: a mode shifted more than {args.alarm_shift_pct:g} % from the baseline")
    print(f"wrote {args.out}")
    return 0
