# Cluttered "photographic" background (terrain, trees, buildings) 60 m away:
# strong parallax against the blade and the tower under a larger hover drift.
base: ideal
name: complex_background
description: cluttered terrain background at 60 m, hover drift x2.5 (parallax), gimballed
seed: 13
background: {kind: cluttered, depth_m: 60.0, brightness: 0.75, contrast: 0.45}
drift: {position_gain: 2.6, attitude_gain: 1.5}
