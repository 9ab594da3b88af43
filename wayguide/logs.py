"""Logging set-up, called only at entry points."""

import logging
import os

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def setup_logging(level: str | None = None) -> None:
    """Configure the root logger once; level from argument or WAYGUIDE_LOG_LEVEL."""
    chosen = (level or os.environ.get("WAYGUIDE_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(level=getattr(logging, chosen, logging.INFO), format=LOG_FORMAT)
