# Ideal session: plain sky, gimballed camera, hover drift as in the real log,
# free decay of the three edgewise modes plus light ambient excitation.
name: ideal
description: edgewise view, 10 m stand-off, plain sky, gimballed camera, free decay + ambient
seed: 11
duration_s: 40.0
fps: 60.0
measure_axis: x
view: edgewise
