# Far: 25 m stand-off, the whole outer blade in view, a few pixels of motion per point.
base: ideal
name: far
description: 25 m stand-off, 22.6 mm/px at the blade, vibration of a few px
seed: 14
stand_off_m: 25.0
blade: {root_xy_m: [0.6, -10.5]}
tower: {x_m: -4.2, flanges_y_m: [-3.0, 4.5]}
points: {blade_spans_m: [4.0, 6.0, 8.0, 10.0, 12.0], blade_size_px: 24, fixed_size_px: 32,
         fixed_xy_m: [[-3.75, -3.6], [-3.75, 3.9]]}
drift: {position_gain: 2.0}
