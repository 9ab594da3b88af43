"""Recordings: MCAP files of raw bus payloads, one channel per key expression.

MCAP so recordings open in Foxglove and the other robotics tools (channels, time index,
metadata); payloads are our msgpack bytes, stored byte for byte (message encoding
``msgpack``, schema name = our schema name). Replay reads them back in log-time order.

A truncated or damaged file is read up to the damage: the error is logged with how many
messages were recovered, and replay goes on with what it has (nothing already read is lost).

Writing: a write that fails (disk full, the card pulled) ends the recording. The writer keeps
what reached the file, ignores later messages, counts what was lost and says so once; ``close``
then raises one :class:`RecordingError`, so no caller takes a file with a gap for a complete
one. ``wayguide record`` also counts the images missing by sequence number (live, the bus drops
images under congestion).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import msgpack
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from schemas.base import peek_schema
from schemas.keys import topic_for_key
from wayguide.errors import RecordingError, SchemaError

log = logging.getLogger(__name__)

MESSAGE_ENCODING = "msgpack"
#: LZ4 chunks: several times faster than zstd on raw frames, still halves depth payloads.
CHUNK_COMPRESSION = CompressionType.LZ4
#: 4 MiB chunks: a few frames each, so a truncated file loses at most a few frames.
CHUNK_SIZE_BYTES = 4 * 1024 * 1024
PROFILE = "wayguide"
#: Metadata record written at the end of a recording (what ``wayguide record`` saw: sequence gaps).
SUMMARY_METADATA = "wayguide.summary"
#: Log the first sequence gap of a key, then one in this many (a slow recorder must not flood the log).
GAP_LOG_EVERY = 100


@dataclass
class Recorded:
    key: str
    log_time_ns: int
    payload: bytes


class RecordingWriter:
    """Append raw payloads by key. Thread-safe; ``close`` flushes the summary.

    ``count``: messages in the recording so far (after a failed write: those that reached the
    file before it). ``failed``: why writing stopped ("" while all is well); from then on
    messages are ignored and counted in ``lost`` (with those of the chunk the failure lost).
    """

    def __init__(self, path: str | os.PathLike, metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fh = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"recording {self.path}: cannot write ({exc})") from None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        # log times: the wall clock at the start, then a monotonic clock (an NTP step while
        # recording would otherwise put a jump into the file that a replay waits out)
        self._t0_wall_ns, self._t0_mono_ns = time.time_ns(), time.monotonic_ns()
        self.count = 0
        self.lost = 0
        self.failed = ""
        #: Messages, and the file offset, up to the last chunk known to be in the file.
        self._saved = 0
        self._saved_offset = 0
        self._closed = False
        self._writer = Writer(self._fh, chunk_size=CHUNK_SIZE_BYTES, compression=CHUNK_COMPRESSION)
        try:
            self._writer.start(profile=PROFILE, library="wayguide")
            if metadata:
                self._writer.add_metadata("wayguide", {k: str(v) for k, v in metadata.items()})
            self._fh.flush()
        except OSError as exc:
            self._closed = True
            self._discard_tail()
            raise RecordingError(f"recording {self.path}: cannot write ({exc})") from None
        self._saved_offset = self._fh.tell()

    def _channel(self, key: str, schema_name: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(name=schema_name, encoding="", data=b"")
                self._schemas[schema_name] = schema_id
            channel = self._writer.register_channel(topic=key, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
            self._channels[key] = channel
        return channel

    def _chunk_written(self, messages: int) -> None:
        """The mcap Writer wrote a chunk (the file grew), holding the first ``messages``: pushed
        to the OS now (a full disk shows here, not in a later write), they are saved. The
        caller holds the lock."""
        self._fh.flush()
        self._saved = messages
        self._saved_offset = self._fh.tell()

    def _fail(self, exc: OSError) -> None:
        """A write failed: keep what is saved, count the rest as lost. Caller holds the lock."""
        self.failed = f"{type(exc).__name__}: {exc}"
        self.lost += self.count - self._saved
        self.count = self._saved
        log.error("recording %s: write failed (%s); %d messages saved, the recording ends here",
                  self.path, self.failed, self._saved)

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        try:
            schema_name = topic_for_key(key).schema.SCHEMA
        except SchemaError:
            schema_name = peek_schema(payload)[0] or "unknown"
        t = self._t0_wall_ns + (time.monotonic_ns() - self._t0_mono_ns) if log_time_ns is None else int(log_time_ns)
        with self._lock:
            if self._closed:
                return
            if self.failed:
                self.lost += 1
                return
            sequence = self.count
            self.count += 1  # taken: saved with its chunk, or lost with it
            try:
                # the Writer cuts a chunk (and writes it) once it is full, in either call
                before = self._fh.tell()
                channel = self._channel(key, schema_name)
                if self._fh.tell() != before:  # a chunk of the earlier messages
                    self._chunk_written(sequence)
                before = self._fh.tell()
                self._writer.add_message(channel_id=channel, log_time=t, data=bytes(payload), publish_time=t,
                                         sequence=sequence)
                if self._fh.tell() != before:  # a chunk ending with this one
                    self._chunk_written(self.count)
            except OSError as exc:
                self._fail(exc)

    def close(self, metadata: dict[str, str] | None = None) -> None:
        """Finish the file (``metadata``: a last metadata record, e.g. what the recorder saw).

        After a failed write the file is cut back to the last saved chunk (a truncated recording
        that reads back exactly ``count`` messages) and one RecordingError is raised; a second
        ``close`` does nothing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if not self.failed:
                try:
                    if metadata:
                        self._writer.add_metadata(SUMMARY_METADATA, {k: str(v) for k, v in metadata.items()})
                    self._writer.finish()
                    self._fh.close()
                except OSError as exc:
                    self._fail(exc)
            if self.failed:
                self._discard_tail()
        if self.failed:
            raise RecordingError(f"recording {self.path}: write failed ({self.failed}); kept the first "
                                 f"{self.count} messages, lost {self.lost}")
        log.info("recording %s: %d messages written", self.path, self.count)

    def _discard_tail(self) -> None:
        """After a failure: close the file and cut it after the last saved chunk. Caller holds the lock."""
        try:
            self._fh.close()  # its buffer may not be writable either; the file is closed all the same
        except OSError as exc:
            log.debug("recording %s: closing after the failure: %s", self.path, exc)
        try:
            os.truncate(self.path, self._saved_offset)
        except OSError as exc:
            log.warning("recording %s: could not cut the partial chunk off (%s); it reads as damaged there",
                        self.path, exc)

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        try:
            self.close()
        except RecordingError as err:  # the exception in flight is the one to see; this one is logged
            log.error("%s", err)


def read_recording(path: str | os.PathLike, on_error: Callable[[str], None] | None = None) -> Iterator[Recorded]:
    """Yield messages in file order (the order they were recorded).

    A damaged tail ends the iteration after logging how many messages were recovered; pass
    ``on_error`` to learn of it programmatically.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording: expected an existing MCAP file, got {str(p)!r}")
    count = 0
    with open(p, "rb") as fh:
        reader = NonSeekingReader(fh, validate_crcs=True)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                count += 1
                yield Recorded(channel.topic, message.log_time, bytes(message.data))
        except Exception as exc:  # mcap raises several types (EndOfFile, InvalidMagic, CRC errors)
            text = f"recording {p} is truncated or damaged after {count} messages: {type(exc).__name__}: {exc}"
            log.error(text)
            if on_error is not None:
                on_error(text)
            if count == 0:
                raise RecordingError(text) from None


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    out: dict[str, str] = {}
    with open(path, "rb") as fh:
        try:
            for record in NonSeekingReader(fh).iter_metadata():
                out.update(dict(record.metadata))
        except Exception as exc:  # damaged file: metadata is optional
            log.warning("recording %s: metadata unreadable (%s)", path, exc)
    return out


#: Fields that carry a time stamp in our messages (headers, sim truth; IMU batches' lists).
STAMP_FIELDS = ("stamp_ns", "true_stamp_ns")
STAMP_LIST_FIELDS = ("stamps_ns",)


def _header_field(payload: bytes, name: str):
    """Field ``name`` of a message payload's header, or None (not msgpack, or no header)."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001 - a corrupt payload has no header; it is replayed / recorded as is
        return None
    return (body.get("header") or {}).get(name) if isinstance(body, dict) else None


def first_stamp_ns(payload: bytes) -> int | None:
    """The header stamp of a message payload, or None (not msgpack, or no header)."""
    stamp = _header_field(payload, "stamp_ns")
    return stamp if isinstance(stamp, int) else None


def header_seq(payload: bytes) -> int | None:
    """The header sequence number of a message payload, or None (not msgpack, or no header)."""
    seq = _header_field(payload, "seq")
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


class SeqGaps:
    """Messages missing from the sequence numbers of the keys the bus may drop (images, dropped
    under congestion live: a slow recorder loses frames without anyone saying so).

    Only those keys: others' numbers are not one per message by design (camera info repeats its
    frame's number, services number the frames they took). A number that goes back (the
    publisher restarted, a replay looped) starts the count of that key again.
    """

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._watched: dict[str, bool] = {}  # key -> whether the bus may drop it (its QoS, once)
        self.by_key: dict[str, int] = {}
        self._gaps_seen = 0
        self._lock = threading.Lock()  # zenoh may call back from several threads

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.by_key.values())

    def observe(self, key: str, payload: bytes) -> int:
        """Messages missing before this one on its key (0: none, or a key not watched)."""
        watched = self._watched.get(key)
        if watched is None:
            from wayguide.bus import qos_for_key

            watched = self._watched[key] = qos_for_key(key).drop
        if not watched:
            return 0
        seq = header_seq(payload)
        if seq is None:
            return 0
        with self._lock:
            last = self._last.get(key)
            self._last[key] = seq
            if last is None or seq <= last + 1:
                return 0
            missing = seq - last - 1
            self.by_key[key] = self.by_key.get(key, 0) + missing
            self._gaps_seen += 1
            tell = self._gaps_seen == 1 or self._gaps_seen % GAP_LOG_EVERY == 0
            total = sum(self.by_key.values())
        if tell:
            log.warning("record: %d message(s) missing on %s (seq %d -> %d; dropped under congestion, the "
                        "recorder too slow?); %d missing in all so far", missing, key, last, seq, total)
        return missing


def _shift_stamps(value, map_ns: Callable[[int], int]):
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if k in STAMP_FIELDS and isinstance(v, int):
                out[k] = map_ns(v)
            elif k in STAMP_LIST_FIELDS and isinstance(v, list):
                out[k] = [map_ns(x) if isinstance(x, int) else x for x in v]
            else:
                out[k] = _shift_stamps(v, map_ns)
        return out
    if isinstance(value, list):
        return [_shift_stamps(v, map_ns) for v in value]
    return value


def restamp_payload(payload: bytes, map_ns: Callable[[int], int]) -> bytes:
    """The payload with every time stamp mapped by ``map_ns``; a payload that is not msgpack (a
    corrupt frame) is returned as it is, for the services to reject as they would live."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001 - see the docstring: forwarded unchanged, counted downstream
        return payload
    return msgpack.packb(_shift_stamps(body, map_ns), use_bin_type=True)


#: A step of the recorded log time larger than this between two messages is no pause (a
#: recording holds tens of messages a second) but the recorder's clock stepped (NTP after boot,
#: in recordings made before the log time was monotonic): the replay goes on at once instead of
#: waiting it out (an hour's step stalled it for an hour, silently).
MAX_LOG_GAP_S = 5.0
#: ... and a step back by more than this (messages of different keys come milliseconds out of
#: order): then the rest would go as fast as possible; the pacing starts again from there.
MAX_LOG_BACK_S = 1.0


class ReplayClock:
    """The pacing of a replay: how long to wait before a message of recorded ``log_time_ns``,
    at ``speed`` (0: never). A jump of the recorded clock (MAX_LOG_GAP_S forward, MAX_LOG_BACK_S
    back) starts the pacing again from that message, logged and counted in ``jumps``."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.jumps = 0
        self._t0_log_ns: int | None = None
        self._t0_s = 0.0
        self._prev_ns: int | None = None

    def restart(self) -> None:
        """A new pass (a loop): pacing from the next message."""
        self._t0_log_ns = self._prev_ns = None

    def delay_s(self, log_time_ns: int, now_s: float) -> float:
        if self.speed <= 0:
            return 0.0
        if self._prev_ns is not None:
            step_s = (log_time_ns - self._prev_ns) / 1e9
            if step_s > MAX_LOG_GAP_S or step_s < -MAX_LOG_BACK_S:
                self.jumps += 1
                log.warning("replay: the recorded clock jumps by %+.1f s between two messages (a clock step "
                            "while recording): replaying on from there", step_s)
                self._t0_log_ns = None
        self._prev_ns = log_time_ns
        if self._t0_log_ns is None:
            self._t0_log_ns, self._t0_s = log_time_ns, now_s
        return self._t0_s + (log_time_ns - self._t0_log_ns) / 1e9 / self.speed - now_s


def replay(
    path: str | os.PathLike,
    put: Callable[[str, bytes], None],
    speed: float = 1.0,
    stop: threading.Event | None = None,
    keys: Callable[[str], bool] | None = None,
    on_error: Callable[[str], None] | None = None,
) -> int:
    """Put every message of a recording, in order. ``speed`` 1 = recorded timing, 0 = as fast as possible."""
    sent = 0
    clock = ReplayClock(speed)
    for rec in read_recording(path, on_error=on_error):
        if stop is not None and stop.is_set():
            break
        if keys is not None and not keys(rec.key):
            continue
        if speed > 0:
            delay = clock.delay_s(rec.log_time_ns, time.monotonic())
            if delay > 0:
                if stop is not None:
                    if stop.wait(delay):
                        break
                else:
                    time.sleep(delay)
        put(rec.key, rec.payload)
        sent += 1
    return sent


# ---------------------------------------------------------------------------------------------
# CLI: wayguide record / wayguide replay
# ---------------------------------------------------------------------------------------------


def _start_cli(parser: argparse.ArgumentParser, argv: list[str] | None):
    """Shared start of `wayguide record` / `replay`: bus flags, logging, signals, the bus."""
    from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
    from wayguide.logs import setup_logging
    from wayguide.node import StopFlag

    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging()
    cfg = bus_config_from_args(args)
    stop = StopFlag()
    stop.install()
    return args, cfg, stop, ZenohBus(cfg)


def main_record(argv: list[str] | None = None) -> int:
    from wayguide.config import effective_path_for, write_effective
    from wayguide.node import entry_point

    @entry_point
    def run(argv):
        parser = argparse.ArgumentParser(prog="wayguide record", description="record bus topics to MCAP")
        parser.add_argument("output", help="MCAP file to write")
        parser.add_argument("--topic", action="append", default=None,
                            help="topic suffix or key expression to record (repeatable; default: everything of the device)")
        parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: until signal)")
        parser.add_argument("--count", type=int, default=0, help="stop after this many messages (0: no limit)")
        args, cfg, stop, bus = _start_cli(parser, argv)
        exprs = [t if t.startswith("wayguide/") else f"wayguide/{cfg.device}/{t}" for t in (args.topic or ["**"])]
        writer = RecordingWriter(args.output, {"device": cfg.device, "topics": json.dumps(exprs)})
        write_effective(effective_path_for(args.output), {"bus": cfg, "record": vars(args)})
        gaps = SeqGaps()

        def on_raw(key: str, payload: bytes) -> None:
            if key.endswith("/alive"):
                return
            gaps.observe(key, payload)
            writer.write(key, payload)
            if args.count and writer.count >= args.count:
                stop.set()

        for e in exprs:
            bus.subscribe_raw(e, on_raw)
        # subscribed: from now on nothing is missed (what starts the publishers may wait for it)
        bus.declare_alive("record")
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        try:
            while not stop.wait(0.1):
                if writer.failed:  # disk full: the writer kept what it could; the error comes from close
                    break
                if deadline and time.monotonic() >= deadline:
                    break
        finally:
            bus.close()
            # raises the one RecordingError of a failed write (entry_point prints it, exit 1)
            writer.close({"seq_gaps": gaps.total, "seq_gaps_by_key": json.dumps(gaps.by_key, sort_keys=True)})
        gap_note = f"; {gaps.total} missing by sequence number (see the log)" if gaps.total else ""
        print(f"recorded {writer.count} messages to {args.output}{gap_note}")
        return 0

    return run(argv)


def main_replay(argv: list[str] | None = None) -> int:
    from wayguide.node import entry_point

    @entry_point
    def run(argv):
        parser = argparse.ArgumentParser(prog="wayguide replay", description="play an MCAP recording onto the bus")
        parser.add_argument("recording")
        parser.add_argument("--speed", type=float, default=1.0, help="1 = recorded timing, 0 = as fast as possible")
        parser.add_argument("--wait-s", type=float, default=1.0, help="wait this long for subscribers before sending")
        args, _cfg, stop, bus = _start_cli(parser, argv)
        errors: list[str] = []
        try:
            stop.wait(args.wait_s)
            n = replay(args.recording, bus.put_raw, speed=args.speed, stop=stop.event, on_error=errors.append)
        finally:
            bus.close()
        if errors:  # played up to the damage (logged with its detail); the run did not replay it all
            raise RecordingError(f"replay: {args.recording} is truncated or damaged; replayed the {n} "
                                 "messages before the damage")
        print(f"replayed {n} messages from {args.recording}")
        return 0

    return run(argv)
