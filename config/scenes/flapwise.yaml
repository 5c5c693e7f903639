# Flap-wise view (camera beside the rotor plane): the study's flap-wise modes.
base: ideal
name: flapwise
description: flap-wise view, modes 2.53 / 6.41 / 8.72 Hz, free decay + ambient
seed: 18
view: flapwise
modes:
  - {frequency_hz: 2.53, damping_ratio: 0.008, order: 1, free_mm: 50.0, ambient_rms_mm: 6.0}
  - {frequency_hz: 6.41, damping_ratio: 0.010, order: 2, free_mm: 12.0, ambient_rms_mm: 2.0}
  - {frequency_hz: 8.72, damping_ratio: 0.012, order: 3, free_mm: 6.0, ambient_rms_mm: 1.0}
