"""``wayguide <command> ...``: one CLI over every service and tool.

Each command is ``module:function`` taking ``argv``; modules load lazily so ``wayguide echo`` does
not import onnxruntime.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "capture": ("services.capture.node:main", "publish camera frames (realsense, bag, webcam, sim, replay)"),
    "sim": ("services.capture.sim.cli:main", "simulate a walk and write a recording with ground truth"),
    "record": ("services.capture.recording:main_record", "record topics to an MCAP file"),
    "replay": ("services.capture.recording:main_replay", "play an MCAP recording back onto the bus"),
    "topics": ("wayguide.tools:main_topics", "list live key expressions with schema and rate"),
    "echo": ("wayguide.tools:main_echo", "print decoded messages of a key expression"),
    "router": ("wayguide.tools:main_router", "run a zenoh router in this process"),
    "odometry": ("services.odometry.node:main", "visual odometry service"),
    "obstacles": ("services.obstacles.node:main", "obstacle, drop-off and overhang service"),
    "crossroad": ("services.crossroad.node:main", "vehicle detection and crossing decision service"),
    "voice": ("services.voice.node:main", "speech and earcon service"),
    "eval": ("wayguide.evaluate:main", "evaluate a service offline (odometry, obstacles, crossroad)"),
    "demo": ("wayguide.demo:main", "run the whole pipeline on a recording (or the real camera)"),
    "certs": ("wayguide.certs:main", "make TLS certificates for a device"),
    "health": ("wayguide.deploy:main_health", "exit 0 when a service's heartbeat is fresh (healthchecks)"),
}


def usage() -> str:
    lines = ["usage: wayguide <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"wayguide: error: unknown command {name!r}; expected one of {sorted(COMMANDS)}", file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    module_name, func_name = target.split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    return int(func(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
