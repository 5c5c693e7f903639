# complex_background's cluttered terrain 60 m behind, at the near scene's 2.5 m stand-off. The hover drift
# of the real log is kept: at 2.5 m it is already ~160 px (complex_background's x2.6 would take the
# points out of the image).
base: near
name: near_complex
description: near (2.5 m) over cluttered terrain at 60 m (parallax), gimballed
seed: 23
background: {kind: cluttered, depth_m: 60.0, brightness: 0.75, contrast: 0.45}
