"""wayguide crossroad service."""
