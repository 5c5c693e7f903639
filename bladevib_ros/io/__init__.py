"""File formats: bags (rosbags), tlog, points.yaml, camera YAML, CSV/JSON outputs."""
