"""wayguide capture service."""
