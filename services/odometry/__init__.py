"""wayguide odometry service."""
