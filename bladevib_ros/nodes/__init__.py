"""rclpy shells: one node = one job. No algorithm lives here."""
