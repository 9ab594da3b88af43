"""Deployment helpers: a router process, container health checks, a bus observer.

    python -m wayguide.deploy router  [bus flags]            # a zenoh router (mode forced to router)
    python -m wayguide.deploy health SERVICE [--timeout-s 3] # exit 0 iff SERVICE is alive and beating
    python -m wayguide.deploy observe [--topic SUFFIX ...]   # JSON lines of what the bus carries

Bus flags and ``WAYGUIDE_BUS_*`` work as for every service (``wayguide.bus.add_bus_arguments``).

``health`` is the compose healthcheck: the service is healthy when its liveliness token
``wayguide/<device>/<service>/alive`` answers a liveliness query *and* a heartbeat
(``<service>/health``) arrives within the timeout in a state other than "error"/"stopping"
(liveliness alone misses a frozen process for the 10 s Zenoh lease). A router has no heartbeat:
its token alone is checked (``router-headset``, ``router-beltpack``).

``observe`` prints one JSON object per line: ``{"t_ns", "key", "msg"}`` for decoded messages of the
chosen topics (image bytes left out), ``{"t_ns", "alive": service, "up": bool}`` for liveliness
changes. The compose tests run it in a container of the headset's network namespace.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import threading
import time

from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
from wayguide.errors import SchemaError
from wayguide.node import HEARTBEAT_PERIOD_S, HEARTBEAT_TIMEOUT_FACTOR, StopFlag, entry_point

log = logging.getLogger(__name__)

#: Wait this long for a heartbeat: the timeout voice's watchdog uses (4 periods of 0.5 s) plus slack.
HEALTH_TIMEOUT_S = HEARTBEAT_PERIOD_S * HEARTBEAT_TIMEOUT_FACTOR + 1.0
#: The topics `observe` prints by default: what the user hears and what decides it.
OBSERVE_DEFAULT = ("voice/event", "voice/request", "crossroad/state", "odometry/pose", "obstacles/hazards",
                   "camera/state", "capture/health", "odometry/health", "obstacles/health", "crossroad/health",
                   "voice/health")
#: Bytes fields (images) are replaced by their length in `observe` output.
BYTES_PLACEHOLDER = "<{} bytes>"


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog)
    add_bus_arguments(p)
    return p


# -- router ---------------------------------------------------------------------------------------


def run_router(argv: list[str] | None) -> int:
    from wayguide.logs import setup_logging

    p = _parser("wayguide.deploy router")
    p.add_argument("--name", default="router", help="liveliness token name (router-headset, router-beltpack)")
    args = p.parse_args(argv)
    setup_logging()
    args.mode = "router"
    config = bus_config_from_args(args)
    stop = StopFlag()
    stop.install()
    bus = ZenohBus(config)
    try:
        bus.declare_alive(args.name)
        log.info("router %s up: listen %s connect %s config %s", args.name, config.listen or "(file)",
                 config.connect or "(file)", config.zenoh_config or "(none)")
        stop.wait()
    finally:
        bus.close()
    return 0


# -- health ---------------------------------------------------------------------------------------


def check_health(bus: ZenohBus, service: str, timeout_s: float = HEALTH_TIMEOUT_S) -> tuple[bool, str]:
    """(healthy, why) for ``service`` as seen from ``bus``."""
    token_key = bus.alive_key(service)
    try:
        replies = list(bus.session.liveliness().get(token_key, timeout=min(timeout_s, 2.0)))
    except Exception as exc:  # a zenoh error here means no answer: unhealthy, and say why
        return False, f"liveliness query failed: {exc}"
    if not any(getattr(r, "ok", None) is not None for r in replies):
        return False, f"no liveliness token {token_key}"
    if service.startswith("router"):
        return True, "token present"
    got = threading.Event()
    last: dict[str, object] = {}

    def on_health(_key, msg) -> None:
        last["msg"] = msg
        got.set()

    try:
        bus.subscribe(f"{service}/health", on_health)
    except SchemaError as exc:
        return False, f"{service} has no heartbeat topic ({exc})"
    if not got.wait(timeout_s):
        return False, f"token present but no heartbeat on {service}/health within {timeout_s:.1f} s (frozen?)"
    msg = last["msg"]
    if msg.state in ("error", "stopping"):
        return False, f"heartbeat says {msg.state}: {msg.detail}"
    return True, f"{msg.state} {msg.detail}".strip()


def run_health(argv: list[str] | None) -> int:
    p = _parser("wayguide.deploy health")
    p.add_argument("service", help="service name (capture, odometry, ..., router-headset)")
    p.add_argument("--timeout-s", type=float, default=HEALTH_TIMEOUT_S, help="wait this long for a heartbeat")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    bus = ZenohBus(bus_config_from_args(args))
    try:
        ok, why = check_health(bus, args.service, args.timeout_s)
    finally:
        bus.close()
    print(f"{args.service}: {'healthy' if ok else 'UNHEALTHY'}: {why}")
    return 0 if ok else 1


# -- observe --------------------------------------------------------------------------------------


def _plain(value):
    if isinstance(value, (bytes, bytearray, memoryview)):
        return BYTES_PLACEHOLDER.format(len(value))
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def message_to_plain(msg) -> dict:
    return {f.name: _plain(getattr(msg, f.name)) if not dataclasses.is_dataclass(getattr(msg, f.name))
            else message_to_plain(getattr(msg, f.name)) for f in dataclasses.fields(msg)}


def run_observe(argv: list[str] | None) -> int:
    p = _parser("wayguide.deploy observe")
    p.add_argument("--topic", action="append", help=f"topic suffix to print (default: {', '.join(OBSERVE_DEFAULT)})")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until signal)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    stop = StopFlag()
    stop.install()
    bus = ZenohBus(bus_config_from_args(args))
    out_lock = threading.Lock()

    def emit(obj: dict) -> None:
        line = json.dumps(obj, default=str)
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def on_msg(key, msg) -> None:
        emit({"t_ns": time.time_ns(), "key": str(key), "msg": message_to_plain(msg)})

    def on_alive(service, up) -> None:
        emit({"t_ns": time.time_ns(), "alive": service, "up": bool(up)})

    try:
        for suffix in args.topic or OBSERVE_DEFAULT:
            bus.subscribe(suffix, on_msg)
        bus.watch_alive(on_alive)
        emit({"t_ns": time.time_ns(), "observer": "ready"})
        stop.wait(args.duration_s or None)
    finally:
        bus.close()
    return 0


# -- the compose command (host side: tests/compose, bench/e2e.py) ---------------------------------

#: Environment variable naming the compose command line, e.g. "docker compose", "docker-compose",
#: "/opt/compose-v2/docker-compose": it overrides the automatic choice.
COMPOSE_ENV = "WAYGUIDE_COMPOSE"
#: Tried in this order when WAYGUIDE_COMPOSE is unset: the v2 CLI plugin, then the standalone
#: binary (docker-compose 1.29 from Debian bookworm, or a v2 binary of that name).
COMPOSE_CANDIDATES = (("docker", "compose"), ("docker-compose",))
#: `compose version` answers in well under a second; a hung engine must not hang the caller.
COMPOSE_PROBE_TIMEOUT_S = 30


@dataclasses.dataclass(frozen=True)
class ComposeCommand:
    argv: tuple[str, ...]
    version: str  # e.g. "1.29.2", "2.26.1-4"

    @property
    def major(self) -> int:
        head = self.version.lstrip("v").split(".")[0]
        return int(head) if head.isdigit() else 0

    def container_name(self, project: str, service: str, index: int = 1) -> str:
        """v1 names containers project_service_1, v2 project-service-1."""
        sep = "_" if self.major == 1 else "-"
        return sep.join([project, service, str(index)])


def _compose_version(argv: tuple[str, ...]) -> str | None:
    import shutil
    import subprocess

    if shutil.which(argv[0]) is None:
        return None
    try:
        proc = subprocess.run([*argv, "version", "--short"], capture_output=True, text=True,
                              timeout=COMPOSE_PROBE_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.info("compose: %s does not answer (%s)", " ".join(argv), exc)
        return None
    out = proc.stdout.strip()
    # `docker compose` without the plugin prints docker's own help (rc 0 on some versions).
    if proc.returncode != 0 or not out or not out.lstrip("v")[:1].isdigit():
        return None
    return out.splitlines()[0].lstrip("v")


def compose_command(env: dict[str, str] | None = None) -> ComposeCommand | None:
    """The compose command to drive compose.yaml with: ``$WAYGUIDE_COMPOSE`` if set (it must work),
    else the first of ``docker compose`` (v2) and ``docker-compose`` (1.29 or v2) that answers."""
    import os
    import shlex

    from wayguide.errors import ConfigError

    env = os.environ if env is None else env
    chosen = env.get(COMPOSE_ENV, "").strip()
    if chosen:
        argv = tuple(shlex.split(chosen))
        version = _compose_version(argv)
        if version is None:
            raise ConfigError(f"{COMPOSE_ENV}={chosen!r}: expected a working compose command "
                              f"(`{chosen} version --short` failed)")
        return ComposeCommand(argv, version)
    for argv in COMPOSE_CANDIDATES:
        version = _compose_version(argv)
        if version is not None:
            return ComposeCommand(argv, version)
    return None


COMMANDS = {"router": run_router, "health": run_health, "observe": run_observe}


@entry_point
def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m wayguide.deploy {{{','.join(COMMANDS)}}} ...", file=sys.stderr)
        return 2
    return COMMANDS[argv[0]](argv[1:])


def main_health(argv: list[str] | None = None) -> int:
    """``wayguide health SERVICE``: for the CLI table."""
    return entry_point(run_health)(argv)


if __name__ == "__main__":
    sys.exit(main())
