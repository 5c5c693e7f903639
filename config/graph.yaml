# Parameters of the live node graph, a standard ROS 2 parameter file:
#   bladevib graph --params config/graph.yaml [--bag DIR] [--points FILE] [--nodes a,b,c] [--processes]
# Default nodes: bag_player, undistort, tracker, drift_compensator, modal_identifier.
# `bladevib analyze` reads the same file, so offline and live runs use the same settings.
#   ros2 run bladevib_ros <node> --ros-args --params-file config/graph.yaml
# Keys are `/**:` (every node) or `/**/<node>:` (that node in any namespace);
# a bare `<node>:` key would not match a node started in a namespace.

/**/bag_player:
  ros__parameters:
    bag: ""                      # bag directory; `bladevib graph --bag DIR` sets it
    rate: 0.0                    # 0 = lockstep with lockstep_topic (never drops); 1.0 = real time
    loop: false
    start_offset_s: 0.0
    lockstep_topic: displacement # the pipeline's last per-frame output (drift_compensator)
    lockstep_type: sensor_msgs/msg/PointCloud2
    lockstep_timeout_s: 2.0      # a frame the pipeline does not answer within this is a stall
    min_subscribers: 1           # wait for the consumers before the first message ...
    wait_timeout_s: 30.0         # ... but not longer than this (node processes on a loaded machine: > 10 s)
    settle_s: 0.5                # ... then this long for late joiners (bag_recorder)
    # wait_for_subscribers: `bladevib graph` sets it from the nodes it starts (docs/graph.md)
    end_grace_s: 1.0             # let the last messages drain before finishing
    exit_on_end: true            # stop the graph when the bag is done
    telemetry: true              # publish telemetry.tlog from the bag directory as mavros topics
    # telemetry_lead_s: `bladevib graph` sets it from drift_compensator's (lockstep: telemetry that far ahead)
    # lockstep_ahead: `bladevib graph` sets it to drift_compensator's smoothing_lag_frames (it answers that late)

/**/undistort:
  ros__parameters:
    camera_info_file: ""         # "" = the camera/camera_info topic (the bag's)
    image_transport: auto        # subscribe camera/image_raw and camera/image_raw/compressed
    interpolation: 1             # cv2.INTER_LINEAR
    output_encoding: mono8

/**/tracker:
  ros__parameters:
    points_file: ""              # `bladevib graph --bag DIR` uses DIR/points.yaml (or --points FILE)
    estimate_scale: true
    scale_interval_frames: 4     # the DSST scale filter every 4th frame (LK refines the scale each frame); 1 = as published
    translation_interval_frames: 4  # the DSST translation filter every 4th frame while all points are valid and steady; 1 = as published

/**/drift_compensator:
  ros__parameters:
    points_file: ""
    mode: fused                  # fixed points + adaptive scale + telemetry
    telemetry_lead_s: 0.1        # a frame uses telemetry stamped up to its stamp + this: > latency + slowest sample period
    attitude_smoothing_s: 0.1    # attitude from a local quadratic fit over +- this (future side: lead - latency); 0 = off
    attitude_smoothing_auto: true  # per attitude field, the half-width that predicts its samples best (after 4 s)
    position_smoothing_s: 0.25   # position and range likewise over +- this (bridges lost fixed points); 0 = off
    smoothing_lag_frames: 3      # scale and rotation smoothed over 3 later frames too: output 3 frames (50 ms) late
    telemetry_wait_s: 0.3        # live: longest a frame waits for that telemetry

/**/modal_identifier:
  ros__parameters:
    points_file: ""
    window_s: 30.0
    hop_s: 1.0
    freq_min_hz: 0.2

/**/mavlink_bridge:             # only live (--nodes ...,mavlink_bridge); a bag's telemetry.tlog is replayed by bag_player
  ros__parameters:
    connection: "udpin:0.0.0.0:14550"

/**/bag_recorder:               # opt-in: --nodes ...,bag_recorder
  ros__parameters:
    output: ""                   # "" = .cache/recordings/<UTC time>
    storage: mcap
    queue_depth: 100
    discovery_period_s: 0.2
