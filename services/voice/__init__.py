"""wayguide voice service."""
