"""The voice service: the only thing that talks to the user.

Subscribes ``voice/request`` (SpeechRequest), ``obstacles/hazards`` (hazard tone),
``crossroad/state`` ("cannot judge" earcon), ``<service>/health`` and the liveliness tokens of
the watched services; publishes ``voice/event`` (SpeechEvent) for everything it says, skips,
suppresses or cuts off, its heartbeat ``voice/health`` and the liveliness token ``voice``.

Threads: zenoh callbacks only hand work over (the scheduler under one lock; preemption cancels
the playing stream right there, so an urgent request cuts speech within a few milliseconds of
arriving); one speaker thread synthesises and writes speech; one earcon thread streams the
tones; the main thread runs the watchdog tick.

``latency_ms`` of a "started" event is from the request's ``header.stamp_ns`` to the first
sample handed to the sound device or file; for "interrupted" it is from the preempting
request's stamp to the cut.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import CrossingState, Obstacles, ServiceHealth, SpeechEvent, SpeechRequest
from services.voice import earcons
from services.voice.backends import (AudioSink, EspeakBackend, OutStream, Synthesis, TtsBackend, is_silent,
                                     make_backend, make_sink)
from services.voice.config import VoiceConfig
from services.voice.phrases import Phrases
from services.voice.scheduler import RANK, Decision, Item, Scheduler
from services.voice.watchdog import Transition, Watchdog
from wayguide.bus import add_bus_arguments, bus_config_from_args
from wayguide.config import config_path, load_section
from wayguide.errors import ConfigError, DeviceError, WayguideError
from wayguide.logs import setup_logging
from wayguide.node import Heartbeat, StopFlag, entry_point, header, run_forever

log = logging.getLogger(__name__)

SERVICE = "voice"
#: How urgent "obstacle detection: <status>" is. Not seeing the floor comes from where the user
#: looks (standing at a kerb looking at the road, or at the horizon): a hint, said after the
#: crossing assistant's decisions. Blind depth, a lost IMU and the rest are faults: high.
DEGRADED_PRIORITY = {"floor_not_in_view": "normal"}
#: "Head height not checked. Raise your head.": where the user looks, like not seeing the floor:
#: a hint at normal priority, after hazards and crossing decisions (high cuts it off), before
#: status chatter. Its key is one: a repeat within the scheduler's cooldown is suppressed.
HEAD_NOT_IN_VIEW_PRIORITY = "normal"
HEAD_NOT_IN_VIEW_KEY = "degraded:obstacles:head"
#: ... and it is worth saying only this long after it became due: once the user has raised the
#: head, "raise your head" is out of date.
HEAD_NOT_IN_VIEW_TTL_S = 3.0
#: Head height back in view for this long ends the episode (the next time down is said again
#: after the debounce): the detector's hysteresis (10 cm, ~2 deg) is less than a walking head's
#: bob, so one frame in view is not "the head came up".
HEAD_IN_VIEW_AGAIN_S = 1.0
#: Obstacles publishes every frame; no judged message for this long and the last one is stale
#: (a stopped service is the watchdog's to announce, not "raise your head").
HEAD_VIEW_STALE_S = 1.0
#: How urgent "<service> stopped" is: without obstacle detection or the camera the user walks
#: blind, so that cuts in at once; the crossing assistant matters at a kerb; odometry least.
WATCHDOG_PRIORITY = {"obstacles": "urgent", "capture": "urgent", "crossroad": "high", "odometry": "normal"}
#: Side hazards (left/right sectors) drive the tone only this close: walls beside a corridor
#: would otherwise beep all the time. Ahead hazards use the tone's whole range.
SIDE_RANGE_M = 1.0
#: Earcon stream chunk: parameters (distance, bearing) update this often.
EARCON_CHUNK_S = 0.02
#: Earcon writes run at most this far ahead of the clock (a device buffer's worth).
EARCON_LEAD_S = 0.06
#: A hazard-tone event is published when the distance moves by at least this much.
EARCON_EVENT_STEP_M = 0.5
#: After the earcon output fails, it is opened again this often: quick enough that a restarted
#: sound server brings the tones back within a stride, slow enough not to spin on a missing device.
EARCON_RETRY_S = 0.2
#: The heartbeat's detail while the earcon output fails (cleared when it works again).
EARCON_FAILED = "earcon output failed"
#: The crossing state counts as stale (stop the "cannot judge" earcon) after this long.
CROSSING_STALE_S = 2.0
#: Speech longer than this is cut to it: nobody can act on a paragraph while walking.
MAX_TEXT_CHARS = 240
TICK_S = 0.05


@dataclass
class _Playback:
    item: Item
    cancel: threading.Event = field(default_factory=threading.Event)
    synthesis: Synthesis | None = None
    stream: OutStream | None = None
    cut_by: Item | None = None
    cut_ns: int | None = None


class VoiceNode:
    def __init__(self, bus, cfg: VoiceConfig, backend: TtsBackend, sink: AudioSink,
                 stop: StopFlag | None = None, urgent_backend: TtsBackend | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.backend = backend
        self.urgent_backend = urgent_backend
        self.sink = sink
        self.stop = stop or StopFlag()
        self.phrases = Phrases(cfg.language)
        self.scheduler = Scheduler(cfg.cooldown_s, cfg.max_pending, cfg.preempt_from, clock=time.time)
        self.watchdog = Watchdog(list(cfg.watched), cfg.heartbeat_timeout_s, cfg.startup_grace_s,
                                 clock=time.monotonic)
        self._cond = threading.Condition()
        self._current: _Playback | None = None
        self._event_seq = itertools.count()
        self._event_lock = threading.Lock()
        self._internal_ids = itertools.count()
        self.counters: dict[str, int] = {"events": 0, "tts_errors": 0, "earcon_events": 0,
                                         "unknown_earcons": 0, "truncated": 0, "loop_errors": 0,
                                         "earcon_errors": 0}
        # earcon inputs (guarded by _hz_lock)
        self._hz_lock = threading.Lock()
        self._hazard: tuple[float, float | None, float] | None = None  # distance, bearing, t_mono
        self._obstacle_status = ("ok", time.monotonic())
        self._degraded_said = False
        self._head_out = (False, time.monotonic())  # obstacles' head_in_view is False, since
        self._head_msg_s: float | None = None  # when obstacles last judged head_in_view
        self._head_said_s: float | None = None  # when it was last said in this episode
        self._crossing_unknown_since: float | None = None
        self._crossing_seen_s: float | None = None
        self._unknown_next_s = 0.0
        self._threads: list[threading.Thread] = []
        self.heartbeat = Heartbeat(bus, SERVICE, self._counters)

    # -- wiring -----------------------------------------------------------------------------------
    def start(self) -> "VoiceNode":
        for service in self.cfg.watched:
            suffix = f"{service}/health"
            try:
                self.bus.subscribe(suffix, self._on_health)
            except WayguideError:
                raise ConfigError(f"config [voice].watched: expected services with a '<service>/health' topic, "
                                  f"got {service!r}") from None
        self.bus.watch_alive(self._on_alive)
        self.bus.subscribe("voice/request", self._on_request)
        self.bus.subscribe("obstacles/hazards", self._on_obstacles)
        self.bus.subscribe("crossroad/state", self._on_crossing)
        self._spawn(self._speaker_loop, "voice-speaker")
        if self.cfg.earcons:
            self._spawn(self._earcon_loop, "voice-earcons")
        self.bus.declare_alive(SERVICE)
        self.heartbeat.start()
        return self

    def _spawn(self, target, name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def close(self) -> None:
        self.stop.set()
        with self._cond:
            pb = self._current
            self._cond.notify_all()
        if pb is not None:
            self._cancel_playback(pb)
        for t in self._threads:
            t.join(timeout=2.0)
        for backend in {id(b): b for b in (self.backend, self.urgent_backend) if b is not None}.values():
            backend.close()
        self.heartbeat.stop()

    def _counters(self) -> dict[str, int]:
        out = dict(self.counters)
        out.update({f"sched_{k}": v for k, v in self.scheduler.stats.as_dict().items()})
        out["pending"] = len(self.scheduler)
        return out

    # -- events -----------------------------------------------------------------------------------
    def _event(self, item: Item, event: str, reason: str = "", latency_ms: float | None = None,
               duration_s: float | None = None, audio_path: str = "") -> None:
        with self._event_lock:
            seq = next(self._event_seq)
            msg = SpeechEvent(header(seq, SERVICE), item.request_id, event, item.text, item.priority,
                              item.category, reason, latency_ms, duration_s, audio_path)
            self.counters["events"] += 1
            try:
                self.bus.publish("voice/event", msg)
            except Exception:  # an event lost must not stop speech; counted in the heartbeat
                self.counters["loop_errors"] += 1
                log.exception("publishing a voice event failed")

    def _publish_decisions(self, decisions: list[Decision]) -> None:
        for d in decisions:
            if d.outcome in ("suppressed", "dropped", "expired"):
                self._event(d.item, d.outcome, d.reason)

    # -- requests ---------------------------------------------------------------------------------
    def _on_request(self, _key: str, msg: SpeechRequest) -> None:
        text = msg.text.strip()
        if len(text) > MAX_TEXT_CHARS:
            self.counters["truncated"] += 1
            log.warning("request %s: text of %d characters cut to %d", msg.request_id, len(text), MAX_TEXT_CHARS)
            text = text[:MAX_TEXT_CHARS]
        item = Item(msg.request_id, text, msg.priority, msg.category, msg.key or msg.request_id,
                    msg.ttl_s, msg.header.stamp_ns / 1e9, msg.bearing_deg, msg.magnitude, msg.source)
        self.submit(item)

    def say(self, text: str, priority: str, category: str, key: str, ttl_s: float,
            magnitude: float | None = None) -> None:
        """Speech the voice service decides itself (watchdog, degraded sensing)."""
        rid = f"voice-{category}-{next(self._internal_ids)}"
        self.submit(Item(rid, text, priority, category, key, ttl_s, time.time(), None, magnitude, SERVICE))

    def submit(self, item: Item) -> None:
        cut: _Playback | None = None
        with self._cond:
            decisions = self.scheduler.submit(item)
            for d in decisions:
                if d.outcome == "preempt" and self._current is not None and self._current.item is d.victim:
                    cut = self._current
                    cut.cut_by = item
            self._cond.notify_all()
        if cut is not None:
            self._cancel_playback(cut)
        self._publish_decisions(decisions)

    @staticmethod
    def _cancel_playback(pb: _Playback) -> None:
        if pb.cut_ns is None:
            pb.cut_ns = time.time_ns()
        pb.cancel.set()
        if pb.stream is not None:
            pb.stream.cancel()
        if pb.synthesis is not None:
            pb.synthesis.cancel()

    # -- speaking ---------------------------------------------------------------------------------
    def _speaker_loop(self) -> None:
        while not self.stop.is_set():
            try:
                with self._cond:
                    item, expired = self.scheduler.next()
                    if item is None and not expired:
                        self._cond.wait(TICK_S)
                        continue
                    pb = None
                    if item is not None:
                        self.scheduler.start(item)  # playing from now: preemption can cut it
                        pb = _Playback(item)
                        self._current = pb
                self._publish_decisions(expired)
                if pb is not None:
                    self._play(pb)
            except Exception:  # the speaker must survive a bad request or a backend hiccup
                self.counters["loop_errors"] += 1
                log.exception("voice speaker loop")
                time.sleep(TICK_S)

    def _play(self, pb: _Playback) -> None:
        item = pb.item
        backend = self.urgent_backend if (item.priority == "urgent" and self.urgent_backend) else self.backend
        stream: OutStream | None = None
        error = ""
        try:
            syn = backend.start(item.text)
            pb.synthesis = syn
            if pb.cancel.is_set():
                syn.cancel()
            trim = backend.trims_silence
            held: list = []  # silent chunks kept back: written only if speech follows them
            for chunk in syn:
                if trim:
                    if is_silent(chunk):
                        if stream is not None:  # leading silence is dropped, inner silence held
                            held.append(chunk)
                        continue
                    if held:
                        chunk = np.concatenate(held + [chunk])
                        held.clear()
                if stream is None:
                    stream = self.sink.open(syn.sample_rate, 1, f"{item.priority}-{item.request_id}")
                    pb.stream = stream
                    if pb.cancel.is_set():
                        stream.cancel()
                first = stream.first_sample_ns is None
                if not stream.write(chunk):
                    break
                if first and stream.first_sample_ns is not None:
                    latency = (stream.first_sample_ns - item.stamp_s * 1e9) / 1e6
                    self._event(item, "started", f"backend {backend.name}, sink {self.sink.name}",
                                latency_ms=max(0.0, latency), audio_path=stream.path)
            if stream is not None:
                stream.drain()
        except DeviceError as exc:
            error = str(exc)
            self.counters["tts_errors"] += 1
            self.heartbeat.set("degraded", f"speech failed: {exc}")
            log.error("speech of %s failed: %s", item.request_id, exc)
        except Exception as exc:  # an output's own error (PortAudioError, OSError of a full disk) or a bug:
            # the utterance is still reported as not said (its source asks again) and the
            # scheduler let go of it, else the same message was suppressed as "playing now"
            error = f"{type(exc).__name__}: {exc}"
            self.counters["tts_errors"] += 1
            self.heartbeat.set("degraded", f"speech failed: {error}")
            log.exception("speech of %s failed", item.request_id)
        finally:
            if stream is not None:
                try:
                    stream.close()
                except Exception as exc:  # closing what failed: the play is already counted
                    log.warning("speech of %s: closing the output: %s", item.request_id, exc)
        with self._cond:
            if self._current is pb:
                self._current = None
            if pb.cancel.is_set() or error:
                self.scheduler.interrupt(item)
            else:
                self.scheduler.finish(item)
        duration = stream.duration_s if stream is not None else 0.0
        path = stream.path if stream is not None else ""
        if error:
            self._event(item, "dropped", f"speech failed: {error}", duration_s=duration, audio_path=path)
        elif stream is None and not pb.cancel.is_set():
            self._event(item, "dropped", "the synthesiser produced no audible audio")
        elif pb.cancel.is_set():
            by = pb.cut_by
            cut_ms = None
            reason = "cancelled"
            if by is not None and pb.cut_ns is not None:
                cut_ms = max(0.0, (pb.cut_ns - by.stamp_s * 1e9) / 1e6)
                reason = f"preempted by {by.priority} {by.request_id}"
            self._event(item, "interrupted", reason, latency_ms=cut_ms, duration_s=duration, audio_path=path)
        else:
            if self.heartbeat.state == "degraded" and self.heartbeat.detail.startswith("speech failed"):
                self.heartbeat.set("ok")
            self._event(item, "finished", "", duration_s=duration, audio_path=path)

    # -- watchdog and health ----------------------------------------------------------------------
    def _on_alive(self, service: str, alive: bool) -> None:
        self.watchdog.on_alive(service, alive)

    def _on_health(self, _key: str, msg: ServiceHealth) -> None:
        self.watchdog.on_health(msg.service, msg.state, msg.detail, msg.period_s)

    def tick(self) -> None:
        """Main-thread work: the watchdog and the degraded-sensing checks."""
        transitions = self.watchdog.poll()
        stopped = [tr for tr in transitions if tr.kind == "stopped"]
        if len(stopped) > 1:
            # A cut link or a crashed belt-pack takes several services at once: one sentence at
            # the most urgent of their priorities, so no warning waits behind another one.
            self._announce_many(stopped)
            transitions = [tr for tr in transitions if tr.kind != "stopped"]
        for tr in transitions:
            self._announce(tr)
        self._check_obstacle_status()
        self._check_head_view()
        with self._cond:  # say "expired" when the ttl runs out, not when the queue reaches it
            expired = self.scheduler.expire()
        self._publish_decisions(expired)

    def _announce(self, tr: Transition) -> None:
        text = {"stopped": self.phrases.service_stopped, "back": self.phrases.service_back,
                "missing": self.phrases.service_missing}[tr.kind](tr.service)
        priority = WATCHDOG_PRIORITY.get(tr.service, "high")
        if tr.kind == "back":
            priority = "high" if priority == "urgent" else priority
        log.warning("watchdog: %s %s (%s)", tr.service, tr.kind, tr.reason)
        key = f"watchdog:{tr.service}"
        with self._cond:
            self.scheduler.forget(key)  # a state change is always news
        self.say(text, priority, "watchdog", key, self.cfg.watchdog_ttl_s)

    def _announce_many(self, stopped: list[Transition]) -> None:
        services = [tr.service for tr in stopped]
        priority = min((WATCHDOG_PRIORITY.get(s, "high") for s in services), key=lambda p: RANK[p])
        for tr in stopped:
            log.warning("watchdog: %s %s (%s)", tr.service, tr.kind, tr.reason)
        key = "watchdog:" + "+".join(sorted(services))
        with self._cond:
            for s in services:
                self.scheduler.forget(f"watchdog:{s}")
            self.scheduler.forget(key)
        self.say(self.phrases.services_stopped(services), priority, "watchdog", key, self.cfg.watchdog_ttl_s)

    def _on_obstacles(self, _key: str, msg: Obstacles) -> None:
        now = time.monotonic()
        best: tuple[float, float | None] | None = None
        for hz in msg.hazards:
            if hz.sector != "ahead" and hz.distance_m > SIDE_RANGE_M:
                continue
            if best is None or hz.distance_m < best[0]:
                best = (hz.distance_m, hz.bearing_deg)
        with self._hz_lock:
            self._hazard = (best[0], best[1], now) if best is not None else None
            if msg.status != self._obstacle_status[0]:
                self._obstacle_status = (msg.status, now)
            if msg.head_in_view is not None:  # None (not judged) is no news either way
                head_out = not msg.head_in_view
                self._head_msg_s = now
                if head_out != self._head_out[0]:
                    self._head_out = (head_out, now)

    def _check_obstacle_status(self) -> None:
        with self._hz_lock:
            status, since = self._obstacle_status
        held = time.monotonic() - since
        if status != "ok" and held >= self.cfg.degraded_after_s and not self._degraded_said:
            self._degraded_said = True
            self.say(self.phrases.service_degraded("obstacles", status), DEGRADED_PRIORITY.get(status, "high"),
                     "degraded", "degraded:obstacles", self.cfg.watchdog_ttl_s)
        elif status == "ok" and self._degraded_said:
            self._degraded_said = False
            self.say(self.phrases.service_ok("obstacles"), "normal", "degraded", "degraded:obstacles",
                     self.cfg.watchdog_ttl_s)

    def _check_head_view(self) -> None:
        """Looking down steeply for head_not_in_view_after_s: said, and again every
        head_not_in_view_repeat_s while the head stays down (repeats within the scheduler's
        cooldown suppressed). The episode ends after HEAD_IN_VIEW_AGAIN_S back in view; raising
        the head needs no answer. Nothing is said on a stale view (obstacles silent)."""
        now = time.monotonic()
        with self._hz_lock:
            head_out, since = self._head_out
            seen = self._head_msg_s
        if seen is None or now - seen > HEAD_VIEW_STALE_S:
            return
        if not head_out:
            if now - since >= HEAD_IN_VIEW_AGAIN_S:
                self._head_said_s = None
            return
        if now - since < self.cfg.head_not_in_view_after_s:
            return
        if self._head_said_s is None or now - self._head_said_s >= self.cfg.head_not_in_view_repeat_s:
            self._head_said_s = now
            self.say(self.phrases.head_not_in_view(), HEAD_NOT_IN_VIEW_PRIORITY, "degraded", HEAD_NOT_IN_VIEW_KEY,
                     HEAD_NOT_IN_VIEW_TTL_S)

    def _on_crossing(self, _key: str, msg: CrossingState) -> None:
        now = time.monotonic()
        with self._hz_lock:
            self._crossing_seen_s = now
            if msg.decision == "UNKNOWN":
                if self._crossing_unknown_since is None:
                    self._crossing_unknown_since = now
                    self._unknown_next_s = now  # play at once on entering UNKNOWN
            else:
                self._crossing_unknown_since = None

    # -- earcons ----------------------------------------------------------------------------------
    def _earcon_event(self, text: str, reason: str) -> None:
        self.counters["earcon_events"] += 1
        rid = f"voice-earcon-{next(self._internal_ids)}"
        self._event(Item(rid, text, "high", "earcon", "earcon", 1.0, time.time()), "earcon", reason)

    def _earcon_inputs(self, now: float) -> tuple[float | None, float | None, bool]:
        with self._hz_lock:
            hz = self._hazard
            distance = bearing = None
            if hz is not None and now - hz[2] <= self.cfg.hazard_stale_s:
                distance, bearing = hz[0], hz[1]
            unknown_due = False
            fresh = self._crossing_seen_s is not None and now - self._crossing_seen_s <= CROSSING_STALE_S
            if self._crossing_unknown_since is not None and fresh and now >= self._unknown_next_s:
                unknown_due = True
                self._unknown_next_s = now + self.cfg.unknown_repeat_s
        return distance, bearing, unknown_due

    @staticmethod
    def _close_quietly(stream: OutStream | None) -> None:
        """Close a stream that failed; a second error from it is logged, not raised (None back)."""
        if stream is not None:
            try:
                stream.close()
            except Exception as exc:  # closing what already broke: nothing left to play
                log.warning("voice earcons: closing the failed output: %s", exc)
        return None

    def _earcon_loop(self) -> None:
        sr = earcons.SAMPLE_RATE_HZ
        n = int(EARCON_CHUNK_S * sr)
        tone = earcons.HazardTone(sr)
        motif = earcons.unknown_motif(sr)
        motif_pos: int | None = None
        stream: OutStream | None = None
        t0 = 0.0
        frames = 0
        last_reported: float | None = None
        failure: str | None = None  # the output's last error, until it works again
        while not self.stop.is_set():
            try:
                now = time.monotonic()
                distance, bearing, unknown_due = self._earcon_inputs(now)
                if unknown_due and motif_pos is None:
                    motif_pos = 0
                    self.counters["unknown_earcons"] += 1
                    self._earcon_event("cannot judge tone", "crossing assistant: UNKNOWN")
                period = earcons.beep_period_s(distance)
                if period is not None and (last_reported is None or abs(distance - last_reported) >= EARCON_EVENT_STEP_M):
                    last_reported = distance
                    what = "continuous" if period == 0 else f"period {period:.2f} s"
                    self._earcon_event(f"hazard tone {distance:.1f} m", f"{what}, bearing {bearing or 0:.0f} deg")
                elif period is None and last_reported is not None:
                    last_reported = None
                    self._earcon_event("hazard tone off", "no hazard in range or obstacles stale")
                if period is None and motif_pos is None:
                    if stream is not None:
                        stream.drain()
                        stream.close()
                        stream = None
                    tone.reset()
                    self.stop.wait(EARCON_CHUNK_S)
                    continue
                if stream is None:
                    stream = self.sink.open(sr, 2, "earcons")
                    t0, frames = time.monotonic(), 0
                chunk = tone.render(n, distance, bearing)
                if motif_pos is not None:
                    part = motif[motif_pos:motif_pos + n]
                    chunk[:len(part)] += part
                    motif_pos += n
                    if motif_pos >= len(motif):
                        motif_pos = None
                stream.write(earcons.to_int16(chunk))
                frames += n
                if failure is not None:
                    failure = None
                    log.info("voice earcons: the output works again")
                    if self.heartbeat.state == "degraded" and self.heartbeat.detail.startswith(EARCON_FAILED):
                        self.heartbeat.set("ok")
                ahead = t0 + frames / sr - EARCON_LEAD_S - time.monotonic()
                if ahead > 0:
                    self.stop.wait(ahead)
            except DeviceError as exc:
                # the output failed (aplay died, the device went away): that stream is not written
                # again, the next chunk opens a new one; until then the service says it is degraded
                self.counters["earcon_errors"] += 1
                self.heartbeat.set("degraded", f"{EARCON_FAILED}: {exc}")
                if str(exc) != failure:  # once per kind of failure, not every retry
                    log.error("voice earcons: %s; opening the output again", exc)
                failure = str(exc)
                stream = self._close_quietly(stream)
                self.stop.wait(EARCON_RETRY_S)
            except Exception as exc:  # earcons must keep going, speech is separate
                self.counters["loop_errors"] += 1
                self.heartbeat.set("degraded", f"{EARCON_FAILED}: {type(exc).__name__}: {exc}")
                if repr(exc) != failure:
                    log.exception("voice earcon loop")
                failure = repr(exc)
                stream = self._close_quietly(stream)
                self.stop.wait(EARCON_RETRY_S)
        if stream is not None:
            stream.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wayguide voice", description="speech and earcon service")
    add_bus_arguments(p)
    g = p.add_argument_group("voice")
    g.add_argument("--backend", choices=["espeak", "piper", "silent"], help="TTS backend (default espeak)")
    g.add_argument("--output", choices=["auto", "device", "wav", "null"], help="where audio goes (default auto)")
    g.add_argument("--output-dir", help="folder for WAV output")
    g.add_argument("--language", help="phrase language (en, de)")
    g.add_argument("--voice", help="espeak-ng voice or piper .onnx")
    g.add_argument("--rate-wpm", type=int, help="speech rate, words per minute")
    g.add_argument("--cooldown-s", type=float, help="same-key cooldown in seconds")
    g.add_argument("--max-pending", type=int, help="bound of the pending queue")
    g.add_argument("--watched", help="comma-separated services to watch ('' for none)")
    g.add_argument("--heartbeat-timeout-s", type=float)
    g.add_argument("--startup-grace-s", type=float)
    g.add_argument("--earcons", action=argparse.BooleanOptionalAction, default=None)
    g.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=None,
                   help="pace wav/null output to real time")
    g.add_argument("--log-level", help="DEBUG, INFO, ...")
    return p


def config_from_args(args: argparse.Namespace) -> VoiceConfig:
    names = ("backend", "output", "output_dir", "language", "voice", "rate_wpm", "cooldown_s", "max_pending",
             "watched", "heartbeat_timeout_s", "startup_grace_s", "earcons", "realtime")
    overrides = {k: getattr(args, k, None) for k in names}
    if overrides.get("watched") is not None and not overrides["watched"].strip():
        overrides["watched"] = []  # "" means watch nothing
    return load_section(VoiceConfig, "voice", config_path(args.config), overrides)


def build_node(bus, cfg: VoiceConfig, stop: StopFlag) -> VoiceNode:
    voice = cfg.voice or Phrases(cfg.language).lang.espeak_voice
    backend = make_backend(cfg.backend, voice, cfg.rate_wpm)
    urgent = None
    if cfg.backend == "piper":  # piper is too slow for the urgent path: espeak-ng takes it
        urgent = EspeakBackend(Phrases(cfg.language).lang.espeak_voice, cfg.rate_wpm)
    sink = make_sink(cfg.output, cfg.output_dir, cfg.realtime)
    log.info("voice: backend %s, output %s, language %s, watching %s", backend.name, sink.name,
             cfg.language, ",".join(cfg.watched) or "nothing")
    return VoiceNode(bus, cfg, backend, sink, stop, urgent)


@entry_point
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    bus_cfg = bus_config_from_args(args)
    cfg = config_from_args(args)
    from wayguide.bus import ZenohBus

    stop = StopFlag()
    stop.install()
    bus = ZenohBus(bus_cfg)
    try:
        node = build_node(bus, cfg, stop).start()
        try:
            run_forever(stop, node.tick, TICK_S)
        finally:
            node.close()
    finally:
        bus.close()
    return 0

