"""Session simulator: renders UAV blade video, telemetry and exact ground truth."""
