"""Results of modal identification: parameters, modes, the modal.json document (interfaces §2)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from bladevib_ros.core import ssi
from bladevib_ros.core.resample import SamplingReport
from bladevib_ros.errors import InputError


class ModalInputError(InputError):
    """Signals that cannot be identified (shape mismatch, too short)."""


@dataclass
class ModalParams:
    freq_min_hz: float = 0.0  # 0: from the record (>= 10 cycles, core/bands.py)
    freq_max_hz: float | None = None  # None: from the channel spectra, at most 0.95 × Nyquist
    snr_min_db: float = 6.0  # ambient detection: FDD s1 over its local floor at the mode
    fdd_only_snr_db: float = 15.0  # an FDD peak without stable SSI poles is a candidate above this
    decay_snr_min_db: float = 15.0  # free decay detection: mode energy over a fitted noise component's (2mσ²)
    welch_segments: int = 4  # window length / Welch segment length (50 % overlap)
    exclude_hz: tuple[float, ...] = ()  # non-structural frequencies (1P, 3P, ...)
    exclude_tol_pct: float = 2.0  # a mode within this of an excluded frequency is rejected
    alias_guard: float = 0.8  # modes above this fraction of Nyquist are flagged as possible aliases
    decay_start_drop_db: float = 10.0  # free decay: the starting poles must lower the peaks this much
    decay_peak_max_db: float = 8.0  # free decay: the fit's residual keeps no more than this at the modes
    max_gap_periods: float = 3.0  # longest gap (in sample periods) interpolated across
    max_missing_fraction: float = 0.25  # a channel missing more of the record is left out (its shape entry too)
    alarm_shift_pct: float = 3.0  # |frequency shift| vs baseline that raises the alarm
    baseline_mac_min: float = 0.8  # a baseline mode matches only with at least this MAC
    whittle: bool = True  # ambient: refine SSI modes by a Whittle fit of the modal coordinate
    whittle_min_bins: float = 2.0  # ... when the half-power bandwidth 2ζf spans this many FFT bins
    ssi: ssi.SsiParams = field(default_factory=ssi.SsiParams)


@dataclass
class Mode:
    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray  # [m] real, max abs 1, largest component positive
    snr_db: float
    n_stable_poles: int
    frequency_cov: float  # reported relative standard uncertainty of f (max of the estimates below)
    damping_cov: float
    au_frequency_cov: float  # Au's floor for this record length
    au_damping_cov: float
    method: str  # "ssi-cov", "ssi-cov+whittle", "ssi-cov+band", "fdd+whittle" (ambient), "decay-fit" (free decay), "ssi-cov-leading"
    mac_fdd: float  # MAC between this shape and the FDD first singular vector at the mode
    energy_snr_db: float = float("nan")  # free decay: mode energy / noise energy over the record, all channels
    possible_alias: bool = False
    alias_candidates_hz: list[float] = field(default_factory=list)
    track_id: int | None = None
    window_std_hz: float | None = None  # spread across windows (sliding or sub-windows)
    baseline: dict | None = None  # {frequency_hz, shift_pct, mac, alarm}
    flags: list[str] = field(default_factory=list)  # near_nyquist, possible_alias, few_cycles, weak, single_channel, fdd_only, harmonic, leading_window
    frequency_std_hz: float = float("nan")  # frequency_cov × frequency
    damping_std: float = float("nan")  # damping_cov × damping
    false_alarm: float | None = None  # leading_window modes: probability that noise alone gives such an onset peak


@dataclass
class ModalResult:
    channels: list[str]
    modes: list[Mode]
    t_start_s: float
    t_end_s: float
    sampling: SamplingReport | None
    excitation: str  # "free_decay", "ambient", "mixed" (a decay plus what it does not explain) or "none"
    rejected: list[dict] = field(default_factory=list)  # {frequency_hz, reason}
    excluded_channels: list[dict] = field(default_factory=list)  # {channel, missing_fraction, reason}: not used
    warnings: list[str] = field(default_factory=list)  # one-line notes on what the record could not support
    windows: list[dict] = field(default_factory=list)
    alarm: bool = False
    params: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def to_dict(self) -> dict:
        """The modal.json document (interfaces §2) plus the extra keys."""
        modes = []
        for md in self.modes:
            d = {"frequency_hz": md.frequency_hz, "damping_ratio": md.damping_ratio,
                 "shape": {c: float(v) for c, v in zip(self.channels, md.shape) if np.isfinite(v)}}
            d.update({k: v for k, v in asdict(md).items() if k not in d})
            modes.append(d)
        return {"modes": modes, "channels": list(self.channels), "t_start_s": self.t_start_s,
                "t_end_s": self.t_end_s, "duration_s": self.duration_s, "excitation": self.excitation,
                "sampling": self.sampling.to_dict() if self.sampling else None, "rejected": self.rejected,
                "excluded_channels": self.excluded_channels, "warnings": self.warnings, "alarm": self.alarm, "windows": self.windows, "params": self.params}

    @classmethod
    def from_dict(cls, doc: dict) -> ModalResult:
        """Rebuild from a modal.json document (only the §2 keys are required)."""
        if not isinstance(doc, dict) or not isinstance(doc.get("modes"), list):
            raise ModalInputError("modal.json needs a 'modes' list")
        channels: list[str] = list(doc.get("channels") or [])
        modes = []
        for i, raw in enumerate(doc["modes"]):
            try:
                f, z, shape = float(raw["frequency_hz"]), float(raw["damping_ratio"]), dict(raw["shape"])
            except (KeyError, TypeError, ValueError):
                raise ModalInputError(f"modal.json mode {i}: needs frequency_hz, damping_ratio and shape") from None
            for c in shape:
                if c not in channels:
                    channels.append(c)
            modes.append((f, z, shape, raw))
        out = []
        nan = float("nan")
        for f, z, shape, raw in modes:
            vec = np.array([float(shape.get(c, np.nan)) for c in channels])
            out.append(Mode(f, z, vec, float(raw.get("snr_db", nan)), int(raw.get("n_stable_poles", 0)),
                            float(raw.get("frequency_cov", nan)), float(raw.get("damping_cov", nan)),
                            float(raw.get("au_frequency_cov", nan)), float(raw.get("au_damping_cov", nan)),
                            str(raw.get("method", "unknown")), float(raw.get("mac_fdd", nan)),
                            track_id=raw.get("track_id"), flags=list(raw.get("flags") or []),
                            frequency_std_hz=float(raw.get("frequency_std_hz", nan)),
                            damping_std=float(raw.get("damping_std", nan))))
        return cls(channels, sorted(out, key=lambda m: m.frequency_hz), float(doc.get("t_start_s", nan)),
                   float(doc.get("t_end_s", nan)), None, str(doc.get("excitation", "unknown")))
