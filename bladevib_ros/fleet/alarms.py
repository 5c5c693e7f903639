"""Sister-blade and baseline alarms from identified frequencies and their uncertainties.

A change is judged in units of its own standard deviation (Hz):
``z_bs = (f_b - f_s) / √(σ_b² + σ_s²)`` against a sister blade ``s``,
``z_t0 = (f_t - f_0) / √(σ_t² + σ_0²)`` against the baseline inspection ``0``. Under
"no change" ``z`` is standard normal, so ``|z| >= Z_ALARM = 3`` is a false alarm in at most
0.27 % of comparisons; the change must also exceed ``MIN_CHANGE_PCT``. Stiffness loss
lowers frequencies (δf/f = δk/2k): a negative ``change_pct`` is the damage signature; a
rise is reported too (ice shed, a point moved).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

#: relative frequency uncertainty used when a mode carries none: above the first mode's reported σ of a
#: 40-s record (0.39 %; its scatter over 30 seeds 0.29 %), so a mode without σ never looks more certain
DEFAULT_REL_STD = 0.005
Z_ALARM = 3.0
MIN_CHANGE_PCT = 0.5
#: two modes of different blades are the same mode when their frequencies differ by less than this
MATCH_REL = 0.08
#: modes not compared: their frequency may be an alias of a higher one, or no stable SSI pole confirms them
UNTRUSTED_FLAGS = frozenset({"near_nyquist", "possible_alias", "fdd_only", "leading_window"})


@dataclass(frozen=True)
class ModeEstimate:
    """One identified mode: frequency and its standard deviation (Hz).

    ``σ`` is the mode's ``frequency_std_hz`` from modal.json (or its ``frequency_cov`` × f when
    larger: the spread over the sliding windows), or ``DEFAULT_REL_STD`` × f when the
    identification gave none. A mode corrected for its inspection's conditions
    (:mod:`bladevib_ros.fleet.conditions`) keeps the measured one as ``raw``.
    """

    frequency_hz: float
    std_hz: float
    flags: tuple[str, ...] = ()
    raw: ModeEstimate | None = None
    corrected_for: tuple[str, ...] = ()

    @classmethod
    def from_modal(cls, mode: dict) -> ModeEstimate:
        """From a modal.json mode: σ the larger of ``frequency_std_hz`` and ``frequency_cov`` × f (the
        window spread raises the latter), ``DEFAULT_REL_STD`` × f when neither is given."""
        f = float(mode["frequency_hz"])
        known = [float(v) for v in (mode.get("frequency_std_hz"), f * float(mode.get("frequency_cov") or "nan"))
                 if v is not None and math.isfinite(float(v)) and float(v) > 0]
        return cls(f, max(known) if known else DEFAULT_REL_STD * f, tuple(mode.get("flags") or ()))

    @property
    def trusted(self) -> bool:
        return not (self.flags and UNTRUSTED_FLAGS.intersection(self.flags))


@dataclass(frozen=True)
class Comparison:
    """A mode's frequency against a reference: change in % and in σ (of the corrected frequencies
    when either was corrected for conditions; ``raw`` is then the comparison as measured)."""

    mode: int  # 1-based number of the mode in the reference
    frequency_hz: float
    reference_hz: float
    change_pct: float
    sigma: float
    consistent: bool = True  # False: a blade above one sister and below another is no outlier
    raw: Comparison | None = None
    corrected_for: tuple[str, ...] = ()

    @property
    def measured_hz(self) -> float:
        return (self.raw or self).frequency_hz

    def alarming(self, z_alarm: float = Z_ALARM, min_change_pct: float = MIN_CHANGE_PCT) -> bool:
        return self.consistent and abs(self.sigma) >= z_alarm and abs(self.change_pct) >= min_change_pct


@dataclass
class Alarm:
    """A comparison that raised an alarm, with where it was found (fleet.json ``alarms``)."""

    turbine: str
    blade: str
    kind: str  # "sister" | "baseline"
    comparison: Comparison
    date: str
    report: str | None = None  # the inspection's report.html
    reference: str = ""  # what it was compared with, in words

    def to_dict(self) -> dict:
        c = self.comparison
        return {"turbine": self.turbine, "blade": self.blade, "mode": c.mode, "change_pct": round(c.change_pct, 4),
                "sigma": round(c.sigma, 3), "kind": self.kind, "frequency_hz": c.frequency_hz,
                "reference_hz": c.reference_hz, "date": self.date, "reference": self.reference, "report": self.report,
                **raw_fields(c)}


def raw_fields(c: Comparison) -> dict:
    """fleet.json's fields of a corrected comparison: for what, and the comparison as measured."""
    if c.raw is None:
        return {}
    return {"corrected_for": list(c.corrected_for), "raw": {"frequency_hz": c.raw.frequency_hz,
            "reference_hz": c.raw.reference_hz, "change_pct": round(c.raw.change_pct, 4),
            "sigma": round(c.raw.sigma, 3)}}


def nearest(f_hz: float, modes: Sequence[ModeEstimate]) -> ModeEstimate | None:
    """The trusted mode of ``modes`` nearest to ``f_hz`` within ``MATCH_REL``, else None."""
    best, gap = None, MATCH_REL * f_hz
    for m in modes:  # a loop, not min(): the fleet report runs this ~10^5 times
        d = abs(m.frequency_hz - f_hz)
        if d <= gap and m.trusted:
            best, gap = m, d
    return best


def compare(mode: ModeEstimate, references: Sequence[ModeEstimate], number: int) -> Comparison:
    """``mode`` against the mean of ``references`` (the same mode elsewhere), in % and in σ; with
    ``raw`` the same of the measured frequencies when any was corrected for conditions."""
    c = _compare(mode, references, number)
    if mode.raw is None and not any(r.raw for r in references):  # as measured: one comparison
        return c
    names = tuple(sorted(set(mode.corrected_for).union(*(r.corrected_for for r in references))))
    return replace(c, raw=_compare(mode.raw or mode, [r.raw or r for r in references], number), corrected_for=names)


def _compare(mode: ModeEstimate, references: Sequence[ModeEstimate], number: int) -> Comparison:
    n = len(references)
    ref_hz = sum(r.frequency_hz for r in references) / n
    var = mode.std_hz ** 2 + sum(r.std_hz ** 2 for r in references) / n ** 2
    change = mode.frequency_hz - ref_hz
    return Comparison(number, mode.frequency_hz, ref_hz, 100.0 * change / ref_hz, change / math.sqrt(var))


def against_sisters(mode: ModeEstimate, sisters: Sequence[ModeEstimate], number: int) -> Comparison:
    """The pairwise comparison of smallest ``|z|``; not ``consistent`` when the blade lies between its sisters.

    A blade stands out from its sisters only when it differs from every one of them in the
    same direction, so its sister comparison is the pairwise one of smallest ``|z|``; a blade
    above one sister and below the other raises nothing. A damaged blade thus raises one
    alarm, not three (its sisters differ from it, but not from each other).
    """
    pairs = [compare(mode, [s], number) for s in sisters]
    closest = min(pairs, key=lambda c: abs(c.sigma))
    if len({c.sigma > 0 for c in pairs}) > 1:
        return replace(closest, consistent=False)
    return closest


def sister_comparisons(blades: dict[str, Sequence[ModeEstimate]]) -> dict[str, list[Comparison]]:
    """Each blade's modes against the same modes of its sisters (same turbine, same campaign).

    Modes are numbered by the turbine's reference list (the blades' median frequency of each
    shared mode, in order), so "mode 1" is the same physical mode on every blade. A mode is
    compared when at least one sister has it (within ``MATCH_REL``).
    """
    out: dict[str, list[Comparison]] = {b: [] for b in blades}
    if len(blades) < 2:
        return out
    for number, f_ref in enumerate(reference_modes(blades), start=1):
        found = {b: nearest(f_ref, modes) for b, modes in blades.items()}
        for b, mine in found.items():
            sisters = [m for s, m in found.items() if s != b and m is not None]
            if mine is not None and sisters:
                out[b].append(against_sisters(mine, sisters, number))
    return out


def reference_modes(blades: dict[str, Sequence[ModeEstimate]]) -> list[float]:
    """Frequencies of the modes the blades share: for each mode of any blade, the median of the
    blades' nearest modes, merged when within ``MATCH_REL``."""
    seen: list[float] = []
    for f in sorted(m.frequency_hz for modes in blades.values() for m in modes if m.trusted):
        if seen and f - seen[-1] <= MATCH_REL * seen[-1]:
            continue
        near = sorted(n.frequency_hz for modes in blades.values() if (n := nearest(f, modes)) is not None)
        seen.append(near[len(near) // 2])
    return seen


def baseline_comparisons(current: Sequence[ModeEstimate], baseline: Sequence[ModeEstimate]) -> list[Comparison]:
    """A blade's modes against the same blade's baseline inspection (numbered by the baseline's modes)."""
    ref = [m for m in sorted(baseline, key=lambda m: m.frequency_hz) if m.trusted]
    out = []
    for number, base in enumerate(ref, start=1):
        mine = nearest(base.frequency_hz, current)
        if mine is not None:
            out.append(compare(mine, [base], number))
    return out


def alarms_of(comparisons: Iterable[Comparison], z_alarm: float = Z_ALARM,
              min_change_pct: float = MIN_CHANGE_PCT) -> list[Comparison]:
    return [c for c in comparisons if c.alarming(z_alarm, min_change_pct)]
