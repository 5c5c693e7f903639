# Near: the study's 2.5 m stand-off (2.3 mm/px at the blade), the outer blade and the tower
# beside it in view; hover drift of the real log (~4x the pixels of the 10 m scenes).
base: ideal
name: near
description: 2.5 m stand-off as in the study, 2.3 mm/px at the blade, plain sky, gimballed camera
seed: 21
stand_off_m: 2.5
blade: {root_xy_m: [-0.17, -11.2]}
tower: {x_m: -2.0, flanges_y_m: [-0.65]}
points: {blade_spans_m: [10.6, 10.9, 11.2, 11.5, 11.8], fixed_xy_m: [[-1.05, -0.45], [-1.05, 0.45]]}
