# Hard-mounted camera: the body attitude (with its 0.5-2 Hz jitter) reaches the
# image directly; no gimbal messages in the telemetry.
base: ideal
name: hard_mounted
description: camera fixed to the airframe, attitude jitter in the modal band, drift up to ~130 px
seed: 16
mount: {kind: hard_mounted}
drift: {position_gain: 2.0, attitude_gain: 1.5}
