# Free decay only: the blade is released at 0.5 s from a static tip deflection.
base: ideal
name: free_decay
description: free decay of the edgewise modes after a release at 0.5 s, no ambient excitation
seed: 17
duration_s: 30.0
excitation: {free_decay: true, ambient: false, release_s: 0.5}
