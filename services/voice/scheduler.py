"""What to say next: priorities, preemption, expiry, cooldown and a bounded queue.

Pure module (no threads, no I/O); the clock is injected, so every rule is unit-testable without
sleeping. The node wraps one :class:`Scheduler` in a lock.

Rules
-----
- Priority order urgent > high > normal > low; FIFO within a priority.
- A request more urgent than what is playing, and at least ``preempt_from`` (default urgent),
  cuts off what is playing: :meth:`submit` answers with a ``preempt`` decision and the node
  cancels playback at once.
- A request whose time to live ran out before its turn is dropped as ``expired``. Its deadline is
  ``min(stamp, received) + ttl``: a sender's clock ahead of ours can not stretch a ttl.
- The same ``key`` is not said again within ``cooldown_s`` of the last time it was said, unless
  the situation changed: the magnitude (distance, time) at most ``CHANGE_RATIO`` of the last one
  said (halved), the text different when neither has a magnitude, or a more urgent priority.
  A request of a key that is playing right now is suppressed the same way.
- No backlog: at most one pending request per key (the newest wins, the older is ``dropped``),
  and at most ``max_pending`` in all (the least urgent, oldest goes first when full). A flood of
  a thousand requests leaves at most ``max_pending`` waiting.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

PRIORITIES: tuple[str, ...] = ("urgent", "high", "normal", "low")
RANK: dict[str, int] = {p: i for i, p in enumerate(PRIORITIES)}  # 0 is the most urgent

#: "The situation changed" when the new magnitude is at most this fraction of the last one said
#: (distance halved, time halved): smaller numbers here are closer hazards, shorter gaps.
CHANGE_RATIO = 0.5
#: Default bound of the pending queue: one utterance is ~1-3 s, so 16 pending is already more
#: than half a minute of speech; anything beyond that would be stale by the time it was said.
DEFAULT_MAX_PENDING = 16
DEFAULT_COOLDOWN_S = 5.0

Outcome = Literal["queued", "preempt", "suppressed", "dropped", "expired"]


@dataclass
class Item:
    """One request as the scheduler sees it (times in seconds on the scheduler's clock)."""

    request_id: str
    text: str
    priority: str
    category: str
    key: str
    ttl_s: float
    stamp_s: float
    bearing_deg: float | None = None
    magnitude: float | None = None
    source: str = ""
    received_s: float = 0.0
    seq: int = 0
    payload: object = None  # anything the node wants back (the decoded request)

    @property
    def rank(self) -> int:
        return RANK[self.priority]

    @property
    def deadline_s(self) -> float:
        return min(self.stamp_s, self.received_s) + self.ttl_s


@dataclass
class Decision:
    """What happened to an item: the node turns each into a SpeechEvent."""

    outcome: Outcome
    item: Item
    reason: str = ""
    victim: Item | None = None  # for "preempt": the item being cut off


@dataclass
class _Said:
    time_s: float
    text: str
    magnitude: float | None
    rank: int


@dataclass
class SchedulerStats:
    submitted: int = 0
    queued: int = 0
    started: int = 0
    finished: int = 0
    interrupted: int = 0
    suppressed: int = 0
    dropped: int = 0
    expired: int = 0
    preemptions: int = 0
    max_pending_seen: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class Scheduler:
    cooldown_s: float = DEFAULT_COOLDOWN_S
    max_pending: int = DEFAULT_MAX_PENDING
    preempt_from: str = "urgent"
    clock: Callable[[], float] = time.time
    pending: dict[str, Item] = field(default_factory=dict)  # key -> newest pending item
    playing: Item | None = None
    stats: SchedulerStats = field(default_factory=SchedulerStats)

    def __post_init__(self) -> None:
        if self.max_pending < 1:
            raise ValueError(f"max_pending: expected >= 1, got {self.max_pending}")
        if self.cooldown_s < 0:
            raise ValueError(f"cooldown_s: expected >= 0, got {self.cooldown_s}")
        if self.preempt_from not in RANK:
            raise ValueError(f"preempt_from: expected one of {PRIORITIES}, got {self.preempt_from!r}")
        self._said: dict[str, _Said] = {}
        self._seq = itertools.count()

    # -- the rules ----------------------------------------------------------------------------
    def changed(self, item: Item, last: _Said) -> str | None:
        """Why ``item`` is a new situation compared with what was last said, or None."""
        if item.rank < last.rank:
            return f"more urgent than last time ({item.priority})"
        if item.magnitude is not None and last.magnitude is not None:
            if item.magnitude <= last.magnitude * CHANGE_RATIO:
                return f"magnitude {item.magnitude:g} <= {CHANGE_RATIO:g} x {last.magnitude:g}"
            return None
        if item.text != last.text:
            return "different text"
        return None

    def _cooldown_reason(self, item: Item, now: float) -> str | None:
        """A reason to suppress ``item`` for its key's cooldown, or None to let it through."""
        playing = self.playing
        if playing is not None and playing.key == item.key:
            last = _Said(now, playing.text, playing.magnitude, playing.rank)
            if self.changed(item, last) is None:
                return f"the same '{item.key}' is playing now"
            return None
        last = self._said.get(item.key)
        if last is None:
            return None
        age = now - last.time_s
        if age >= self.cooldown_s:
            return None
        if self.changed(item, last) is not None:
            return None
        return f"cooldown: '{item.key}' said {age:.1f} s ago (cooldown {self.cooldown_s:g} s), situation unchanged"

    def submit(self, item: Item) -> list[Decision]:
        """Take a new request; return what happened (to it and to anything it displaced)."""
        now = self.clock()
        if not item.received_s:
            item.received_s = now
        item.seq = next(self._seq)
        self.stats.submitted += 1
        out: list[Decision] = []
        if item.deadline_s <= now:
            self.stats.expired += 1
            return [Decision("expired", item, f"ttl {item.ttl_s:g} s already over on arrival "
                                             f"({now - item.deadline_s:.2f} s late)")]
        reason = self._cooldown_reason(item, now)
        if reason is not None:
            self.stats.suppressed += 1
            out.append(Decision("suppressed", item, reason))
            # The new request repeats what the user was just told, and it is newer than anything
            # still pending under its key: that older request is out of date ("Wait" queued behind
            # "Cross now", then the decision went back to CROSS) and must not be said after it.
            out += self._supersede_pending(item, " (itself a repeat, suppressed)")
            return out
        out += self._supersede_pending(item)
        self.pending[item.key] = item
        # Bounded: drop the least urgent, oldest pending item (possibly the new one).
        while len(self.pending) > self.max_pending:
            victim = max(self.pending.values(), key=lambda it: (it.rank, -it.seq))
            del self.pending[victim.key]
            self.stats.dropped += 1
            out.append(Decision("dropped", victim, f"queue full ({self.max_pending} pending), least urgent goes"))
        self.stats.max_pending_seen = max(self.stats.max_pending_seen, len(self.pending))
        if item.key not in self.pending:
            return out  # the new one was the victim
        self.stats.queued += 1
        playing = self.playing
        if self._outranks_playing(item):
            self.stats.preemptions += 1
            out.append(Decision("preempt", item, f"{item.priority} cuts off {playing.priority}", victim=playing))
        elif self._supersedes_playing(item):
            # What is playing is out of date: "Cross now" must not wait (and expire) behind the
            # "Wait ..." it replaces.
            self.stats.preemptions += 1
            out.append(Decision("preempt", item, f"newer '{item.key}' replaces the one playing", victim=playing))
        else:
            out.append(Decision("queued", item))
        return out

    def expire(self) -> list[Decision]:
        """Drop every pending item whose ttl ran out."""
        now = self.clock()
        out = []
        for key, it in list(self.pending.items()):
            if it.deadline_s <= now:
                del self.pending[key]
                self.stats.expired += 1
                out.append(Decision("expired", it, f"ttl {it.ttl_s:g} s ran out before its turn "
                                                 f"({now - it.received_s:.2f} s after arrival)"))
        return out

    def next(self) -> tuple[Item | None, list[Decision]]:
        """The item to play now (most urgent, oldest first), and the expiries found on the way.

        Does not mark it playing: call :meth:`start` when its first sample is written.
        """
        expired = self.expire()
        if not self.pending:
            return None, expired
        best = min(self.pending.values(), key=lambda it: (it.rank, it.seq))
        del self.pending[best.key]
        return best, expired

    def start(self, item: Item) -> None:
        self.playing = item
        self.stats.started += 1
        self._said[item.key] = _Said(self.clock(), item.text, item.magnitude, item.rank)

    def finish(self, item: Item) -> None:
        if self.playing is item:
            self.playing = None
        self.stats.finished += 1

    def interrupt(self, item: Item) -> None:
        """``item`` was cut off: it does not count as said, so the same key may be said again."""
        if self.playing is item:
            self.playing = None
        self.stats.interrupted += 1
        said = self._said.get(item.key)
        if said is not None and said.text == item.text:
            del self._said[item.key]

    def should_preempt(self, item: Item) -> bool:
        return self._outranks_playing(item) or self._supersedes_playing(item)

    def _supersede_pending(self, item: Item, note: str = "") -> list[Decision]:
        """Drop the older request pending under ``item``'s key (newest per key)."""
        older = self.pending.pop(item.key, None)
        if older is None:
            return []
        self.stats.dropped += 1
        return [Decision("dropped", older, f"superseded by newer request {item.request_id} of '{item.key}'{note}")]

    def _outranks_playing(self, item: Item) -> bool:
        """More urgent than what is playing, and urgent enough to cut it off (``preempt_from``)."""
        playing = self.playing
        return playing is not None and item.rank <= RANK[self.preempt_from] and item.rank < playing.rank

    def _supersedes_playing(self, item: Item) -> bool:
        """A newer request of the key being said, of another category (a changed decision: WAIT
        -> CROSS), at least as urgent. A new detail of the same category waits its turn."""
        playing = self.playing
        return (playing is not None and playing.key == item.key and item.category != playing.category
                and item.rank <= playing.rank)

    def forget(self, key: str) -> None:
        """Clear a key's cooldown (the node does it when a watched service changes state)."""
        self._said.pop(key, None)

    def __len__(self) -> int:
        return len(self.pending)
