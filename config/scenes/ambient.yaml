# Ambient-only excitation (no release): stationary random response of the modes, 60 s.
base: ideal
name: ambient
description: ambient (filtered white noise) excitation only, 60 s, 10 m stand-off
seed: 15
duration_s: 60.0
excitation: {free_decay: false, ambient: true}
modes:
  - {frequency_hz: 2.58, damping_ratio: 0.010, order: 1, ambient_rms_mm: 12.0}
  - {frequency_hz: 11.36, damping_ratio: 0.012, order: 2, ambient_rms_mm: 3.0}
  - {frequency_hz: 22.3, damping_ratio: 0.015, order: 3, ambient_rms_mm: 1.2}
