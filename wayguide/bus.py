"""The bus: a thin layer over eclipse-zenoh 1.x, and an in-memory fake with the same interface.

Services speak in topic suffixes (``"camera/front/color"``); the bus prefixes
``wayguide/<device>/``, encodes with the schema bound to the key and decodes on receipt. A payload
that does not decode is logged (rate-limited), counted in :attr:`Bus.stats` and never reaches
the callback: a malformed message can not crash a service.

One-host default with no flags: the first process binds ``tcp/127.0.0.1:7447`` and every later
one connects to it (gossip then meshes the peers), so two shells find each other over loopback
without multicast. Tests pass explicit endpoints and keep multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from schemas.base import Message
from schemas.keys import ALIVE_TOPIC, ROOT, key as make_key, topic_for_key
from wayguide.errors import BusError, SchemaError

log = logging.getLogger(__name__)

#: The loopback rendezvous port of the no-flag default (Zenoh's usual port).
DEFAULT_LOOPBACK_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_LOOPBACK_PORT}"
#: Log the first decode error of a key, then one in this many, so a flood can't drown the log.
DECODE_ERROR_LOG_EVERY = 100

#: Schemas whose messages Zenoh may drop under congestion: a newer frame replaces them anyway.
DROPPABLE_SCHEMAS = frozenset({"ColorImage", "DepthImage", "MaskImage"})
#: What the user must hear without delay: hazards, crossing decisions, speech and its events.
#: They go first in every queue on the way (zenoh keeps one queue per priority on each link) and
#: are sent at once, not batched (``express``): a 100-byte warning never waits behind a 600 KB frame.
SAFETY_SCHEMAS = frozenset({"Obstacles", "CrossingState", "SpeechRequest", "SpeechEvent"})


@dataclass(frozen=True)
class Qos:
    """How zenoh carries one key: congestion control, priority, express (no batching)."""

    drop: bool  # DROP under congestion (else BLOCK)
    priority: str  # a zenoh.Priority member name
    express: bool


#: Images: dropped under congestion, lowest data priority (a fresher frame is on its way).
IMAGE_QOS = Qos(drop=True, priority="DATA_LOW", express=False)
#: Safety messages: never dropped, first in line, not batched.
SAFETY_QOS = Qos(drop=False, priority="INTERACTIVE_HIGH", express=True)
#: Everything else (IMU, poses, truth, health, control): never dropped, zenoh's default priority.
DEFAULT_QOS = Qos(drop=False, priority="DATA", express=False)


def qos_for_key(key: str, lossless_images: bool = False) -> Qos:
    """The QoS of a full key (unknown keys get the default: blocking, never silently lost).

    ``lossless_images``: images block too (a file replayed as fast as its consumers take it, for
    a recording or an evaluation that needs every frame; live, a stale frame is worth dropping)."""
    try:
        schema = topic_for_key(key).schema.SCHEMA
    except SchemaError:
        return DEFAULT_QOS
    if schema in DROPPABLE_SCHEMAS:
        return replace(IMAGE_QOS, drop=False) if lossless_images else IMAGE_QOS
    if schema in SAFETY_SCHEMAS:
        return SAFETY_QOS
    return DEFAULT_QOS

Callback = Callable[[str, Message], None]
RawCallback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]


@dataclass
class BusConfig:
    """How a process joins the bus (section ``[bus]``, env ``WAYGUIDE_BUS_*``)."""

    device: str = "wg0"
    mode: str = "peer"  # peer | client | router
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    multicast: bool = False
    zenoh_config: str = ""  # a zenoh JSON5 file; flags above are applied on top of it
    compress_images: bool = False  # JPEG colour / PNG depth, for links between hosts
    loopback_port: int = DEFAULT_LOOPBACK_PORT  # rendezvous port of the no-flag default

    def validate(self) -> None:
        from wayguide.errors import ConfigError

        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"config [bus].mode: expected peer, client or router, got {self.mode!r}")
        if not self.device or "/" in self.device or "*" in self.device:
            raise ConfigError(f"config [bus].device: expected one key segment, got {self.device!r}")
        if self.mode == "client" and not self.connect:
            raise ConfigError("config [bus].connect: a client needs at least one endpoint to connect to")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every service shares."""
    g = parser.add_argument_group("bus")
    g.add_argument("--device", help="device name, the <device> of wayguide/<device>/... (default wg0)")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="zenoh mode (default peer)")
    g.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    g.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    g.add_argument("--multicast", action=argparse.BooleanOptionalAction, default=None, help="multicast scouting")
    g.add_argument("--zenoh-config", help="zenoh JSON5 configuration file")
    g.add_argument("--compress", dest="compress_images", action=argparse.BooleanOptionalAction, default=None,
                   help="compress images (JPEG colour, PNG depth) for links across hosts")
    g.add_argument("--config", help="wayguide TOML config file (else $WAYGUIDE_CONFIG)")


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    from wayguide.config import config_path, load_section

    overrides = {k: getattr(args, k, None) for k in
                 ("device", "mode", "connect", "listen", "multicast", "zenoh_config", "compress_images")}
    return load_section(BusConfig, "bus", config_path(getattr(args, "config", None)), overrides)


@dataclass
class BusStats:
    published: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    received: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    decode_errors: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    callback_errors: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def totals(self) -> dict[str, int]:
        return {
            "published": sum(self.published.values()),
            "received": sum(self.received.values()),
            "decode_errors": sum(self.decode_errors.values()),
            "callback_errors": sum(self.callback_errors.values()),
        }


class BaseBus:
    """What services use. Subclasses provide the transport primitives."""

    def __init__(self, device: str, compress_images: bool = False):
        self.device = device
        self.compress_images = compress_images
        #: Images block under congestion instead of being dropped (set before the first publish;
        #: see :func:`qos_for_key`).
        self.lossless_images = False
        self.stats = BusStats()
        self._lock = threading.Lock()

    # -- keys -------------------------------------------------------------------------------
    def key(self, suffix: str) -> str:
        return make_key(self.device, suffix)

    def alive_key(self, service: str) -> str:
        return f"{ROOT}/{self.device}/{service}/{ALIVE_TOPIC}"

    # -- typed API --------------------------------------------------------------------------
    def publish(self, suffix: str, msg: Message) -> None:
        full = self.key(suffix)
        expected = topic_for_key(full).schema
        if not isinstance(msg, expected):
            raise SchemaError(f"publish {full}: expected {expected.SCHEMA}, got {type(msg).__name__}")
        self.put_raw(full, msg.encode())
        with self._lock:
            self.stats.published[full] += 1

    def subscribe(self, suffix: str, callback: Callback, device: str | None = None):
        """Typed subscription to one topic (``device`` defaults to ours; ``"*"`` for all)."""
        full = f"{ROOT}/{device or self.device}/{suffix}"
        if device != "*":
            topic_for_key(make_key(device or self.device, suffix))  # raises on unknown topic
        return self.subscribe_raw(full, self._decoding(callback))

    def _decoding(self, callback: Callback) -> RawCallback:
        def on_raw(key: str, payload: bytes) -> None:
            try:
                msg = topic_for_key(key).schema.decode(payload)
            except SchemaError as exc:
                with self._lock:
                    self.stats.decode_errors[key] += 1
                    n = self.stats.decode_errors[key]
                if n == 1 or n % DECODE_ERROR_LOG_EVERY == 0:
                    log.error("dropped a malformed message on %s (%d so far): %s", key, n, exc)
                return
            with self._lock:
                self.stats.received[key] += 1
            try:
                callback(key, msg)
            except Exception:  # a bug in a handler must not kill the transport thread
                with self._lock:
                    self.stats.callback_errors[key] += 1
                log.exception("handler for %s failed", key)

        return on_raw

    # -- transport primitives (subclasses) --------------------------------------------------
    def put_raw(self, key: str, payload: bytes) -> None:
        raise NotImplementedError

    def subscribe_raw(self, key_expr: str, callback: RawCallback):
        raise NotImplementedError

    def declare_alive(self, service: str):
        raise NotImplementedError

    def watch_alive(self, callback: AliveCallback, pattern: str | None = None):
        """Call ``callback(service, alive)`` for every liveliness token of this device (history too)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _service_of_alive_key(key: str) -> str:
    parts = str(key).split("/")
    return parts[2] if len(parts) >= 4 else str(key)


class ZenohBus(BaseBus):
    """The real bus over eclipse-zenoh 1.x."""

    def __init__(self, config: BusConfig):
        super().__init__(config.device, config.compress_images)
        import zenoh

        self._zenoh = zenoh
        self.config = config
        self._publishers: dict[str, Any] = {}
        self._handles: list[Any] = []
        self.session = self._open(config)

    def _build(self, config: BusConfig, listen: list[str], connect: list[str]):
        zenoh = self._zenoh
        if config.zenoh_config:
            path = Path(config.zenoh_config)
            if not path.is_file():
                raise BusError(f"zenoh config: expected an existing file, got {str(path)!r}")
            zc = zenoh.Config.from_file(str(path))
        else:
            zc = zenoh.Config()
        try:
            zc.insert_json5("mode", json.dumps(config.mode))
            zc.insert_json5("scouting/multicast/enabled", json.dumps(bool(config.multicast)))
            if listen:
                zc.insert_json5("listen/endpoints", json.dumps(listen))
            if connect:
                zc.insert_json5("connect/endpoints", json.dumps(connect))
        except Exception as exc:  # zenoh raises ZError for bad values
            raise BusError(f"zenoh config: {exc}") from None
        return zc

    def _open(self, config: BusConfig):
        zenoh = self._zenoh
        explicit = bool(config.listen or config.connect or config.zenoh_config or config.mode != "peer")
        try:
            if explicit:
                return zenoh.open(self._build(config, config.listen, config.connect))
            # No flags: try to be the loopback rendezvous, else join the one that exists.
            rendezvous = f"tcp/127.0.0.1:{config.loopback_port}"
            try:
                session = zenoh.open(self._build(config, [rendezvous], []))
                log.info("bus: listening on %s (first on this host)", rendezvous)
                return session
            except zenoh.ZError:
                session = zenoh.open(self._build(config, ["tcp/127.0.0.1:0"], [rendezvous]))
                log.info("bus: joined %s", rendezvous)
                return session
        except zenoh.ZError as exc:
            raise BusError(f"could not open the zenoh session: {exc}") from None

    def put_raw(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._declare_publisher(key)
            self._publishers[key] = pub
        pub.put(payload)

    def _declare_publisher(self, key: str):
        """Images may be dropped under congestion (the next frame supersedes them); every other
        message (truth, decisions, speech, control, IMU) blocks rather than vanish silently; safety
        messages go first and unbatched (:func:`qos_for_key`)."""
        z = self._zenoh
        qos = qos_for_key(key, self.lossless_images)
        return self.session.declare_publisher(
            key, congestion_control=z.CongestionControl.DROP if qos.drop else z.CongestionControl.BLOCK,
            priority=getattr(z.Priority, qos.priority), express=qos.express)

    def subscribe_raw(self, key_expr: str, callback: RawCallback):
        def on_sample(sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._handles.append(sub)
        return sub

    def declare_alive(self, service: str):
        token = self.session.liveliness().declare_token(self.alive_key(service))
        self._handles.append(token)
        return token

    def watch_alive(self, callback: AliveCallback, pattern: str | None = None):
        expr = pattern or f"{ROOT}/{self.device}/*/{ALIVE_TOPIC}"

        def on_sample(sample) -> None:
            alive = sample.kind == self._zenoh.SampleKind.PUT
            callback(_service_of_alive_key(str(sample.key_expr)), alive)

        sub = self.session.liveliness().declare_subscriber(expr, on_sample, history=True)
        self._handles.append(sub)
        return sub

    def close(self) -> None:
        for handle in reversed(self._handles):
            try:
                handle.undeclare()
            except Exception as exc:  # already gone with the session
                log.debug("undeclare failed: %s", exc)
        self._handles.clear()
        try:
            self.session.close()
        except Exception as exc:  # zenoh may time out closing when a peer froze
            log.warning("bus: closing the zenoh session: %s", exc)


# ---------------------------------------------------------------------------------------------
# The fake: same interface, in memory, synchronous delivery (deterministic unit tests).
# ---------------------------------------------------------------------------------------------


def key_matches(expr: str, key: str) -> bool:
    """Zenoh-style matching: ``*`` one chunk, ``**`` any number of chunks (zero included)."""
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        if e[i] == "*" or e[i] == k[j]:
            return match(i + 1, j + 1)
        return False

    return match(0, 0)


class FakeNetwork:
    """What several FakeBus instances share: the subscriptions and the live tokens."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.subs: list[tuple[str, RawCallback]] = []
        self.alive_watchers: list[tuple[str, AliveCallback]] = []
        self.tokens: dict[str, int] = defaultdict(int)
        self.log: list[tuple[float, str, bytes]] = []


class _FakeHandle:
    def __init__(self, undeclare: Callable[[], None]):
        self._undeclare = undeclare

    def undeclare(self) -> None:
        self._undeclare()


class FakeBus(BaseBus):
    def __init__(self, device: str = "wg0", network: FakeNetwork | None = None, compress_images: bool = False):
        super().__init__(device, compress_images)
        self.network = network or FakeNetwork()
        self._mine: list[_FakeHandle] = []

    def put_raw(self, key: str, payload: bytes) -> None:
        with self.network.lock:
            self.network.log.append((time.monotonic(), key, bytes(payload)))
            targets = [cb for expr, cb in self.network.subs if key_matches(expr, key)]
        for cb in targets:
            cb(key, bytes(payload))

    def subscribe_raw(self, key_expr: str, callback: RawCallback):
        entry = (key_expr, callback)
        with self.network.lock:
            self.network.subs.append(entry)

        def undeclare() -> None:
            with self.network.lock:
                if entry in self.network.subs:
                    self.network.subs.remove(entry)

        handle = _FakeHandle(undeclare)
        self._mine.append(handle)
        return handle

    def _notify(self, key: str, alive: bool) -> None:
        with self.network.lock:
            watchers = [cb for expr, cb in self.network.alive_watchers if key_matches(expr, key)]
        for cb in watchers:
            cb(_service_of_alive_key(key), alive)

    def declare_alive(self, service: str):
        key = self.alive_key(service)
        with self.network.lock:
            self.network.tokens[key] += 1
        self._notify(key, True)
        done = False

        def undeclare() -> None:
            nonlocal done
            if done:
                return
            done = True
            with self.network.lock:
                self.network.tokens[key] -= 1
                gone = self.network.tokens[key] <= 0
            if gone:
                self._notify(key, False)

        handle = _FakeHandle(undeclare)
        self._mine.append(handle)
        return handle

    def watch_alive(self, callback: AliveCallback, pattern: str | None = None):
        expr = pattern or f"{ROOT}/{self.device}/*/{ALIVE_TOPIC}"
        entry = (expr, callback)
        with self.network.lock:
            self.network.alive_watchers.append(entry)
            present = [k for k, n in self.network.tokens.items() if n > 0 and key_matches(expr, k)]
        for k in present:
            callback(_service_of_alive_key(k), True)

        def undeclare() -> None:
            with self.network.lock:
                if entry in self.network.alive_watchers:
                    self.network.alive_watchers.remove(entry)

        handle = _FakeHandle(undeclare)
        self._mine.append(handle)
        return handle

    def close(self) -> None:
        for h in reversed(self._mine):
            h.undeclare()
        self._mine.clear()


def open_bus(config: BusConfig) -> ZenohBus:
    return ZenohBus(config)
