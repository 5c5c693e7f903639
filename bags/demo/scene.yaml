modes:
- frequency_hz: 2.58
  damping_ratio: 0.01
  order: 1
  shape: {P1: 0.559597, P2: 0.666548, P3: 0.776317, P4: 0.887759, P5: 1.0}
- frequency_hz: 11.36
  damping_ratio: 0.012
  order: 2
  shape: {P1: -0.822131, P2: -0.480328, P3: -0.042721, P4: 0.460824, P5: 1.0}
aliased_modes: []
fps: 30.0
duration_s: 20.0
measure_axis: x
stand_off_m: 10.0
width: 1280
height: 720
mm_per_px_blade: 9.021098
mm_per_px_fixed: 9.246625
reference_length_mm: 3500.0
frames_written: 598
frames_dropped: 2
max_image_drift_px: 80.148
max_scale_change: 0.03136
point_spans_m: {P1: 8.2, P2: 9.15, P3: 10.1, P4: 11.05, P5: 12.0}
telemetry_messages: {GIMBAL_DEVICE_ATTITUDE_STATUS: 525, LOCAL_POSITION_NED: 630, ATTITUDE: 1050, DISTANCE_SENSOR: 420, HEARTBEAT: 42,
  SYSTEM_TIME: 42}
scene_hash: 532f9db4eef316b4
scene:
  name: demo
  description: 20 s, 30 fps, 720p demo with drift x2 and an illumination ramp x2 at 8 s
  seed: 21
  fps: 30.0
  duration_s: 20.0
  width: 1280
  height: 720
  t0_unix_s: 1700000000.0
  measure_axis: x
  view: edgewise
  stand_off_m: 10.0
  camera:
    hfov_deg: 60.0
    principal_offset_px: [3.2, -2.1]
    distortion: [-0.12, 0.05, 0.0004, -0.0003, 0.0]
    heading_deg: 35.0
    altitude_m: 60.0
  blade:
    length_m: 13.0
    root_xy_m: [0.4, -10.4]
    angle_deg: 3.0
    chord_root_m: 1.6
    chord_tip_m: 0.45
    leading_fraction: 0.35
    edge_blur_px: 0.6
    brightness: 0.68
    soiling: 0.012
    spots_per_m: 14.0
  tower:
    x_m: -3.4
    diameter_m: 2.6
    depth_offset_m: 0.25
    brightness: 0.62
    features: 26
    flanges_y_m: [-1.2, 2.9]
  background: {kind: sky, depth_m: 400.0, brightness: 0.92, gradient: 0.1, contrast: 0.35}
  modes:
  - {frequency_hz: 2.58, damping_ratio: 0.01, order: 1, free_mm: 40.0, ambient_rms_mm: 6.0}
  - {frequency_hz: 11.36, damping_ratio: 0.012, order: 2, free_mm: 8.0, ambient_rms_mm: 1.5}
  excitation: {release_s: 0.5, ambient: true, free_decay: true}
  drift:
    spectra:
      north_m: {rms: 0.10705, corner_hz: 0.1839, slope: 4.893, band_rms: 0.00213}
      east_m: {rms: 0.09928, corner_hz: 0.206, slope: 5.457, band_rms: 0.00483}
      down_m: {rms: 0.0318, corner_hz: 0.02, slope: 2.211, band_rms: 0.0}
      roll_deg: {rms: 1.37465, corner_hz: 0.5938, slope: 3.856, band_rms: 0.23662}
      pitch_deg: {rms: 0.63255, corner_hz: 0.627, slope: 4.263, band_rms: 0.0254}
      yaw_deg: {rms: 0.16223, corner_hz: 0.1681, slope: 2.522, band_rms: 0.04408}
    position_gain: 2.0
    attitude_gain: 1.5
    forward_gain: 0.5
  mount: {kind: gimballed, stabilisation_residual: 0.03, yaw_follow_s: 2.0, pitch_deg: 0.0}
  illumination:
    ramps:
    - {start_s: 8.0, duration_s: 1.0, factor: 2.0}
    flicker_amplitude: 0.02
    flicker_hz: 4.3
    vignetting: 0.08
  sensor: {exposure_s: 0.004, blur_samples: 2, read_noise_dn: 0.7, shot_noise_gain: 0.006, jpeg_quality: 80, full_scale: 118.0}
  timing: {capture_jitter_s: 0.0003, stamp_noise_s: 0.0001, drop_probability: 0.004, bag_latency_s: 0.012}
  telemetry:
    enabled: true
    boot_offset_s: 734.25
    gimbal_boot_offset_s: 731.62
    clock_drift_ppm: 35.0
    latency_s: 0.018
    latency_jitter_s: 0.004
    unix_offset_s: -0.0042
    rates_hz: {ATTITUDE: 50, LOCAL_POSITION_NED: 30, GIMBAL_DEVICE_ATTITUDE_STATUS: 25, DISTANCE_SENSOR: 20, SYSTEM_TIME: 2,
      HEARTBEAT: 1}
    attitude_noise_deg: 0.05
    attitude_bias_deg: [0.15, -0.1, 0.8]
    position_noise_m: 0.02
    position_bias_m: [0.3, -0.2, 0.1]
    range_noise_m: 0.03
    gimbal_noise_deg: 0.02
  points:
    blade_spans_m: [8.2, 9.15, 10.1, 11.05, 12.0]
    blade_size_px: 32
    fixed_size_px: 48
    fixed_xy_m:
    - [-2.95, -1.6]
    - [-2.95, 1.9]
