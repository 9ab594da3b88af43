"""Bus tools: ``wayguide topics``, ``wayguide echo``, ``wayguide router``.

``topics`` subscribes to ``wayguide/**`` for a few seconds and prints every live key with its
schema, message rate and mean size, plus the liveliness tokens present. ``echo`` prints decoded
messages of a key expression (images summarised: shape, dtype, min/max, centre value).
``router`` runs a zenoh router in this Python process (mode router, listen endpoints).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import defaultdict

from schemas.base import peek_schema
from schemas.images import summarize
from schemas.keys import ROOT, decode_for_key, topic_for_key
from schemas.messages import ColorImage, DepthImage, MaskImage
from wayguide.errors import SchemaError

log = logging.getLogger(__name__)

#: Byte fields longer than this are shown by length only in echo.
MAX_BYTES_SHOWN = 16


def _expr(text: str, device: str) -> str:
    """A topic suffix or a full key expression -> a full key expression."""
    return text if text.startswith(f"{ROOT}/") or text.startswith("**") else f"{ROOT}/{device}/{text}"


def _start(parser: argparse.ArgumentParser, argv: list[str] | None):
    """Shared start of the bus tools: bus flags, quiet logging, signals, the bus -> (args, stop, bus)."""
    from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
    from wayguide.logs import setup_logging
    from wayguide.node import StopFlag

    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging("WARNING")
    stop = StopFlag()
    stop.install()
    return args, stop, ZenohBus(bus_config_from_args(args))


class TopicStats:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.count: dict[str, int] = defaultdict(int)
        self.bytes: dict[str, int] = defaultdict(int)
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.schema: dict[str, str] = {}
        self.alive: dict[str, bool] = {}

    def on_raw(self, key: str, payload: bytes) -> None:
        now = time.monotonic()
        with self.lock:
            self.count[key] += 1
            self.bytes[key] += len(payload)
            self.first.setdefault(key, now)
            self.last[key] = now
            if key not in self.schema:
                name, version = peek_schema(payload)
                try:
                    bound = topic_for_key(key).schema
                    tag = f"{name} v{version}" if name else "not msgpack"
                    if (name, version) != (bound.SCHEMA, bound.VERSION):
                        tag += f" (expected {bound.SCHEMA} v{bound.VERSION})"
                except SchemaError:
                    tag = f"{name} v{version} (unknown key)" if name else "unknown"
                self.schema[key] = tag

    def rows(self, window_s: float) -> list[dict]:
        out = []
        with self.lock:
            for key in sorted(self.count):
                n = self.count[key]
                span = self.last[key] - self.first[key]
                rate = (n - 1) / span if n > 1 and span > 0 else n / window_s
                out.append({"key": key, "schema": self.schema.get(key, ""), "count": n,
                            "rate_hz": round(rate, 2), "mean_bytes": self.bytes[key] // n})
        return out


def main_topics(argv: list[str] | None = None) -> int:
    from wayguide.node import entry_point

    @entry_point
    def run(argv):
        p = argparse.ArgumentParser(prog="wayguide topics", description="list live key expressions with schema and rate")
        p.add_argument("--duration", type=float, default=2.0, help="seconds to listen (default 2)")
        p.add_argument("--json", action="store_true", help="print JSON instead of a table")
        p.add_argument("--all-devices", action="store_true", help="listen to wayguide/** (default: this device)")
        args, stop, bus = _start(p, argv)
        stats = TopicStats()
        expr = f"{ROOT}/**" if args.all_devices else f"{ROOT}/{bus.device}/**"
        try:
            bus.subscribe_raw(expr, stats.on_raw)

            def on_alive(service: str, alive: bool) -> None:
                with stats.lock:
                    stats.alive[service] = alive

            bus.watch_alive(on_alive, f"{ROOT}/*/*/alive" if args.all_devices else None)
            stop.wait(args.duration)
        finally:
            rows = stats.rows(args.duration)
            alive = sorted(s for s, a in stats.alive.items() if a)
            bus.close()
        if args.json:
            print(json.dumps({"topics": rows, "alive": alive}, indent=2))
            return 0
        if not rows:
            print(f"no messages on {expr} in {args.duration:.1f} s")
        else:
            w = max(len(r["key"]) for r in rows)
            print(f"{'key':<{w}}  {'schema':<24} {'rate Hz':>8} {'msgs':>6} {'bytes':>9}")
            for r in rows:
                print(f"{r['key']:<{w}}  {r['schema']:<24} {r['rate_hz']:>8.2f} {r['count']:>6} {r['mean_bytes']:>9}")
        print("alive: " + (", ".join(alive) if alive else "(no liveliness tokens)"))
        return 0

    return run(argv)


def _plain(value, full: bool):
    if isinstance(value, bytes):
        if full or len(value) <= MAX_BYTES_SHOWN:
            return value.hex()
        return f"<{len(value)} bytes>"
    if isinstance(value, dict):
        return {k: _plain(v, full) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v, full) for v in value]
    return value


def describe(key: str, payload: bytes) -> dict:
    """A printable dict of one message (images summarised), or the decode error."""
    try:
        msg = decode_for_key(key, payload)
    except SchemaError as exc:
        return {"key": key, "error": str(exc), "bytes": len(payload)}
    body = _plain(msg.to_dict(), False)
    if isinstance(msg, (ColorImage, DepthImage, MaskImage)):
        body.pop("data", None)
        try:
            body["image"] = summarize(msg)
        except SchemaError as exc:
            body["image"] = {"error": str(exc)}
    return {"key": key, "schema": msg.SCHEMA, **body}


def main_echo(argv: list[str] | None = None) -> int:
    from wayguide.node import Inbox, entry_point

    @entry_point
    def run(argv):
        p = argparse.ArgumentParser(prog="wayguide echo", description="print decoded messages of a key expression")
        p.add_argument("key", help="topic suffix (camera/front/depth) or key expression (wayguide/*/camera/**)")
        p.add_argument("--count", type=int, default=0, help="stop after this many messages (0: until signal)")
        p.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds (0: never)")
        p.add_argument("--json", action="store_true", help="one JSON object per line")
        args, stop, bus = _start(p, argv)
        inbox: Inbox[tuple[str, bytes]] = Inbox(maxlen=256)
        expr = _expr(args.key, bus.device)
        n = 0
        deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
        try:
            bus.subscribe_raw(expr, lambda k, b: inbox.put((k, b)))
            while not stop.is_set() and (not args.count or n < args.count):
                if deadline is not None and time.monotonic() > deadline:
                    break
                item = inbox.get(timeout=0.1)
                if item is None or item[0].endswith("/alive"):
                    continue
                d = describe(*item)
                n += 1
                if args.json:
                    print(json.dumps(d, default=str), flush=True)
                else:
                    head = d.pop("key")
                    print(f"--- {head}", flush=False)
                    print(json.dumps(d, indent=1, default=str), flush=True)
        finally:
            bus.close()
        if inbox.dropped:
            print(f"wayguide echo: {inbox.dropped} messages dropped (printing too slow)", file=sys.stderr)
        return 0 if (not args.count or n >= args.count) else 1

    return run(argv)


def main_router(argv: list[str] | None = None) -> int:
    """``wayguide router``: a zenoh router in this process, with the shared bus flags and a
    liveliness token (one implementation: ``wayguide.deploy.run_router``)."""
    from wayguide.deploy import run_router
    from wayguide.node import entry_point

    return entry_point(run_router)(argv)
