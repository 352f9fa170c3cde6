"""Range detection: LIDAR scans and odometry to a tri-state wall map."""
