# Parameters of the live node graph, a standard ROS 2 parameter file:
#   bladevib graph --params config/graph.yaml [--bag DIR] [--points FILE] [--nodes a,b,c] [--processes]
#   ros2 run bladevib_ros <node> --ros-args --params-file config/graph.yaml
# `bladevib analyze` reads the same file, so offline and live runs use the same settings.
# Every default is declared in code (docs/parameters.md, generated, lists them all); this file
# holds only the deliberate deviations from them, each with its reason.
# Keys are `/**:` (every node) or `/**/<node>:` (that node in any namespace);
# a bare `<node>:` key would not match a node started in a namespace.

/**/bag_player:
  ros__parameters:
    rate: 0.0                    # a bag is replayed in lockstep with the pipeline (never drops a frame); the node alone plays in real time
    wait_timeout_s: 30.0         # node processes on a loaded 2-core machine take > 10 s to start

/**/modal_identifier:
  ros__parameters:
    freq_min_hz: 0.2             # no mode below 0.2 Hz: a long record's 10-cycle floor would reach lower, into the hover's residual drift
