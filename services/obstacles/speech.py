"""Hazards -> SpeechRequest: short phrases, priorities, one key per sector and kind.

- urgent: an obstacle, wall, overhang or drop-off *ahead* closer than ``urgent_distance_m``:
  "Stop. Step down ahead, one metre." (voice cuts off whatever it is saying);
- high: the same ahead farther away, up to ``speak_distance_m``;
- normal: hazards left / right up to ``urgent_distance_m`` (the corridor is what matters), walls
  alongside excepted (a corridor has them all the way: no warning);
- "unknown" ahead (no depth where the floor should be) is said at normal priority.
``key`` = ``obstacles:<sector>:<kind>``; ``magnitude`` = the distance, so voice repeats a warning
inside its cooldown when the hazard came closer. A request is made when a hazard first appears,
when it changes kind, when it came closer by REPEAT_CLOSER_M, or after ``speech_repeat_s``.

A hazard the user is not closing in on (standing at a kerb, waiting for a gap) is a reminder, not
news: its time-based repeats come one priority lower (an "urgent" one no longer cuts off the
crossing assistant's "Wait. Car from the right.") and each one waits twice as long as the last,
up to STANDING_REPEAT_MAX_S. Coming closer, or a new hazard, starts over at full priority.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from schemas.messages import Hazard, Header, SpeechRequest

#: Say a standing hazard again when it came this much closer (metres).
REPEAT_CLOSER_M = 0.5
#: Longest wait between reminders of a hazard that is not coming closer (a minute of waiting at
#: a kerb hears it ~4 times: 3, 6, 12, 24 s with the default speech_repeat_s).
STANDING_REPEAT_MAX_S = 30.0
#: One priority lower, for reminders.
_LOWER = {"urgent": "high", "high": "normal", "normal": "low", "low": "low"}

_WHAT = {
    "obstacle": "Obstacle",
    "wall": "Wall",
    "overhang": "Head height obstacle",
    "drop_off": "Step down",
    "unknown": "Cannot see the ground",
}
_WHERE = {"ahead": "ahead", "left": "on the left", "right": "on the right"}
_NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}


def say_distance(distance_m: float) -> str:
    """Distances as a listener wants them: to the half metre, in words."""
    if distance_m < 0.75:
        return "very close"
    halves = round(distance_m * 2) / 2
    whole = int(halves)
    half = halves - whole >= 0.5
    if whole == 0:
        return "half a metre"
    word = _NUMBERS.get(whole, str(whole))
    if half:
        return f"{word} and a half metres"
    return f"{word} metre" if whole == 1 else f"{word} metres"


def phrase(hz: Hazard, urgent: bool) -> str:
    text = f"{_WHAT[hz.kind]} {_WHERE[hz.sector]}, {say_distance(hz.distance_m)}."
    return f"Stop. {text}" if urgent else text


def priority_of(hz: Hazard, cfg) -> str | None:
    """Priority of a hazard, or None when it is not worth saying."""
    if hz.distance_m > cfg.speak_distance_m:
        return None
    if hz.kind == "unknown":
        return "normal" if hz.sector == "ahead" else None
    if hz.sector == "ahead":
        return "urgent" if hz.distance_m <= cfg.urgent_distance_m else "high"
    if hz.kind == "wall":
        return None  # a wall alongside is what a corridor is: saying it every few seconds is noise
    return "normal" if hz.distance_m <= cfg.urgent_distance_m else None


@dataclass
class _Said:
    kind: str
    distance_m: float
    t_s: float
    reminders: int = 0  # time-based repeats since it last came closer (or first appeared)


class SpeechPolicy:
    """Decides what to say for each frame's hazards (stateful: no repeating every frame)."""

    def __init__(self, cfg, source: str = "obstacles") -> None:
        self.cfg = cfg
        self.source = source
        self._said: dict[str, _Said] = {}
        self._ids = itertools.count(1)

    def requests(self, hazards: list[Hazard], now_s: float, header: Header) -> list[SpeechRequest]:
        out = []
        present = set()
        for hz in hazards:
            prio = priority_of(hz, self.cfg)
            if prio is None:
                continue
            key = f"obstacles:{hz.sector}:{hz.kind}"
            present.add(key)
            prev = self._said.get(key)
            news = prev is None or hz.distance_m <= prev.distance_m - REPEAT_CLOSER_M
            reminders = 0
            if not news:
                wait_s = min(self.cfg.speech_repeat_s * 2 ** prev.reminders, STANDING_REPEAT_MAX_S)
                if now_s - prev.t_s < wait_s:
                    continue
                reminders = prev.reminders + 1
                prio = _LOWER[prio]
            # A reminder keeps the distance it was last news at: creeping closer by less than
            # REPEAT_CLOSER_M per reminder must still add up to news.
            said_m = hz.distance_m if news else prev.distance_m
            self._said[key] = _Said(hz.kind, said_m, now_s, reminders)
            out.append(SpeechRequest(header, f"{self.source}-{next(self._ids)}", phrase(hz, prio == "urgent"), prio,
                                     "obstacle", key, self.cfg.speech_ttl_s, hz.bearing_deg,
                                     round(hz.distance_m, 2), self.source))
        # Forget what is gone, so it is said again at once when it comes back.
        for key in list(self._said):
            if key not in present:
                del self._said[key]
        # Most urgent first (voice preempts anyway; this keeps one frame's order sensible).
        rank = {"urgent": 0, "high": 1, "normal": 2, "low": 3}
        out.sort(key=lambda r: (rank[r.priority], r.magnitude or 0.0))
        return out
