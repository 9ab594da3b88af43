"""Shared test set-up: the repo root on sys.path and the path of the shared data."""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = SHARED / "data"
    if not path.is_dir():
        pytest.fail(f"shared data expected at {path} (set WAYGUIDE_SHARED_DIR)")
    return path
