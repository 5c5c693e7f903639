# illumination's ramps (x2 in 1 s at 4 s, x0.5 at 9 s) and flicker at the near scene's 2.5 m stand-off.
base: near
name: near_illumination
description: near (2.5 m) with an illumination ramp x2 in 1 s at 4 s, back x0.5 at 9 s, 3 % flicker
seed: 22
illumination: {ramps: [{start_s: 4.0, duration_s: 1.0, factor: 2.0}, {start_s: 9.0, duration_s: 1.0, factor: 0.5}],
               flicker_amplitude: 0.03, flicker_hz: 4.3}
sensor: {full_scale: 118.0}
