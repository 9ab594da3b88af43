"""wayguide services: capture, odometry, obstacles, crossroad, voice."""
