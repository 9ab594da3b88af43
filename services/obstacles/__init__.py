"""wayguide obstacles service."""
