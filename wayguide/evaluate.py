"""``wayguide eval <odometry|obstacles|crossroad> ...``: offline evaluation of one service."""

from __future__ import annotations

import importlib
import sys

TARGETS = {
    "odometry": "services.odometry.evaluate",
    "obstacles": "services.obstacles.evaluate",
    "crossroad": "services.crossroad.evaluate",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in TARGETS:
        print(f"usage: wayguide eval {{{'|'.join(TARGETS)}}} ...", file=sys.stderr)
        return 2
    module = importlib.import_module(TARGETS[argv[0]])
    return int(module.main(argv[1:]) or 0)
