# Illumination change: the sun comes out (x2 within 1 s) and goes behind a cloud
# again 5 s later, with a slight flicker; the exposure is set for the dim start.
# Both ramps fall inside the benchmarks' short sessions (6 s: the first; 12 s: both).
base: ideal
name: illumination
description: ideal view with an illumination ramp x2 in 1 s at 4 s, back x0.5 at 9 s, 3 % flicker
seed: 12
illumination: {ramps: [{start_s: 4.0, duration_s: 1.0, factor: 2.0}, {start_s: 9.0, duration_s: 1.0, factor: 0.5}],
               flicker_amplitude: 0.03, flicker_hz: 4.3}
sensor: {full_scale: 118.0}
