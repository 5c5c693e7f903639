# The bundled demo session (bags/demo/): hover drift and an illumination ramp so
# that drift compensation and photometric robustness both matter; small enough
# to commit (regenerate: bladevib simulate demo bags/demo).
base: ideal
name: demo
description: 20 s, 30 fps, 720p demo with drift x2 and an illumination ramp x2 at 8 s
seed: 21
duration_s: 20.0
fps: 30.0
drift: {position_gain: 2.0, attitude_gain: 1.5}
illumination: {ramps: [{start_s: 8.0, duration_s: 1.0, factor: 2.0}], flicker_amplitude: 0.02, flicker_hz: 4.3}
sensor: {full_scale: 118.0, jpeg_quality: 80, read_noise_dn: 0.7, shot_noise_gain: 0.006}
timing: {drop_probability: 0.004}
# 30 fps: only modes below the 15 Hz Nyquist frequency (22.3 Hz would alias to 7.7 Hz)
modes:
  - {frequency_hz: 2.58, damping_ratio: 0.010, order: 1, free_mm: 40.0, ambient_rms_mm: 6.0}
  - {frequency_hz: 11.36, damping_ratio: 0.012, order: 2, free_mm: 8.0, ambient_rms_mm: 1.5}
