"""What the crossing assistant says (pure: decisions in, SpeechRequests out).

Decisions are spoken at priority "high" when they change (and WAIT / UNKNOWN are repeated every
:attr:`Speaker.repeat_s`); "hurry" and "go back" are "urgent". A CROSS request lives only
:data:`CROSS_TTL_S`: a "cross now" heard late is worse than none.

The speaker listens to what voice did with its requests (:meth:`Speaker.on_voice_event`): a
decision, alarm or veer warning that voice could not say in full (it expired behind other speech,
was dropped, or was cut off by an urgent obstacle warning) is asked for again, as it stands now,
on the next step. Without that, a "Wait. Car from the right." lost behind two obstacle warnings
was only repeated after :attr:`Speaker.repeat_s`, and a lost "Cross now." never.
"""

from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass

from schemas.messages import SpeechRequest
from wayguide.node import header

SOURCE = "crossroad"
CROSS_TTL_S = 1.5
DECISION_TTL_S = 3.0
URGENT_TTL_S = 1.5
#: A warning of what the device no longer watches on the road is said again this often while it
#: lasts: one sentence every few seconds, so it is neither missed nor talked over the traffic.
WARNING_REPEAT_S = 5.0
#: voice/event outcomes that mean the user did not hear the request in full.
NOT_HEARD = frozenset({"expired", "dropped", "interrupted"})
#: Keys asked for again when not heard. The road's announcement is context only: the decision
#: that follows says the same ("Wait. Car from the right.").
RESAY_KEYS = frozenset({"crossroad:decision", "crossroad:alarm", "crossroad:veer"})
#: Not more often than this per key (a voice that drops everything must not be flooded: at the
#: 10 Hz decision rate a lost request would otherwise come back every step).
RESAY_MIN_INTERVAL_S = 1.0
NUMBER_WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
                "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen",
                "nineteen", "twenty"]


def number_words(n: float) -> str:
    k = int(max(0, n))  # round down: never promise more time than measured
    if k < len(NUMBER_WORDS):
        return NUMBER_WORDS[k]
    return str(k)


def vehicle_word(class_name: str) -> str:
    return {"car": "Car", "truck": "Truck", "bus": "Bus", "motorcycle": "Motorcycle",
            "bicycle": "Bicycle"}.get(class_name, "Vehicle")


def decision_text(decision: str, reason: str, side: str, clear_for_s: float | None,
                  class_name: str | None = None) -> str | None:
    side_word = side if side in ("left", "right") else "side"
    if decision == "CROSS":
        if clear_for_s is not None:
            s = number_words(clear_for_s)
            return f"Cross now. Road clear for {s} second{'s' if s != 'one' else ''}."
        return "Cross now."
    if decision == "WAIT":
        if class_name:
            return f"Wait. {vehicle_word(class_name)} from the {side_word}."
        if "light" in reason:
            return "Wait. Traffic light is red."
        return f"Wait. {reason[0].upper()}{reason[1:]}."
    if decision == "UNKNOWN":
        return f"I cannot judge this road: {reason}."
    if decision == "ARRIVED":
        return "You reached the other side."
    return None


@dataclass
class Said:
    key: str
    text: str
    t_s: float
    request_id: str = ""


class Speaker:
    def __init__(self, repeat_s: float = 6.0, boot: str | None = None) -> None:
        self.repeat_s = repeat_s
        self._seq = itertools.count()
        self._last: dict[str, Said] = {}
        # Request ids are unique across restarts (voice may still report on a dead process's ids).
        self._boot = boot if boot is not None else f"{os.getpid():x}{time.time_ns() % 0xFFFFFF:x}"
        self._lost_at: dict[str, float] = {}  # key -> when its last request was reported not heard

    def _req(self, t_s: float, text: str, priority: str, key: str, ttl_s: float,
             magnitude: float | None = None, category: str = "crossing") -> SpeechRequest:
        n = next(self._seq)
        rid = f"{SOURCE}-{self._boot}-{n}"
        self._last[key] = Said(key, text, t_s, rid)
        return SpeechRequest(header(n, SOURCE), rid, text, priority, category, key, ttl_s,
                             None, magnitude, SOURCE)

    def on_voice_event(self, t_s: float, request_id: str, event: str) -> bool:
        """What voice did with a request; True when a request of ours was not heard and will be
        asked for again (the next decision of its key is treated as new)."""
        if event not in NOT_HEARD:
            return False
        # Only the newest request of its key counts: an older one was replaced on purpose.
        key = next((k for k, last in self._last.items() if last.request_id == request_id), None)
        if key is None or key not in RESAY_KEYS:
            return False
        if t_s - self._lost_at.get(key, -RESAY_MIN_INTERVAL_S) < RESAY_MIN_INTERVAL_S:
            return False
        self._lost_at[key] = t_s
        del self._last[key]
        return True

    def on_decision(self, t_s: float, decision: str, reason: str, side: str, clear_for_s: float | None,
                    class_name: str | None = None) -> SpeechRequest | None:
        text = decision_text(decision, reason, side, clear_for_s, class_name)
        if text is None:
            return None
        key = "crossroad:decision"
        last = self._last.get(key)
        category = decision.lower()
        changed = last is None or last.text.split(".")[0] != text.split(".")[0]
        if decision == "CROSS":
            # Say it once per CROSS episode (not again for a different "clear for" number).
            if last is not None and last.text.startswith("Cross now"):
                return None
            return self._req(t_s, text, "high", key, CROSS_TTL_S, clear_for_s, category)
        if changed or (last is not None and last.text != text and decision != "ARRIVED") or \
                (decision in ("WAIT", "UNKNOWN") and t_s - last.t_s >= self.repeat_s):
            if not changed and last is not None and last.text != text and t_s - last.t_s < 2.0:
                return None  # same decision, new detail: not more often than every 2 s
            return self._req(t_s, text, "high", key, DECISION_TTL_S, None, category)
        return None

    def on_alarm(self, t_s: float, alarm: str, class_name: str, side: str) -> SpeechRequest | None:
        key = "crossroad:alarm"
        text = f"{'Hurry' if alarm == 'hurry' else 'Go back'}! {vehicle_word(class_name)} from the {side}."
        last = self._last.get(key)
        if last is not None and last.text == text and t_s - last.t_s < 2.0:
            return None
        return self._req(t_s, text, "urgent", key, URGENT_TTL_S, None, "crossing_alarm")

    def on_veer(self, t_s: float, veer: str) -> SpeechRequest | None:
        key = "crossroad:veer"
        turn = "left" if veer == "right" else "right"
        text = f"Veering {veer}. Turn {turn} a little."
        last = self._last.get(key)
        if last is not None and t_s - last.t_s < 3.0:
            return None
        return self._req(t_s, text, "high", key, DECISION_TTL_S, None, "crossing_veer")

    def on_warning(self, t_s: float, cause: str, text: str) -> SpeechRequest | None:
        """What the device no longer watches while the user is on the road (a camera lost, the
        position unknown): high (an urgent "Go back!" still cuts it), said again every
        WARNING_REPEAT_S while it lasts."""
        key = f"crossroad:warning:{cause}"
        last = self._last.get(key)
        if last is not None and last.text == text and t_s - last.t_s < WARNING_REPEAT_S:
            return None
        return self._req(t_s, text, "high", key, DECISION_TTL_S, None, "crossing_warning")

    def on_road(self, t_s: float, side: str) -> SpeechRequest | None:
        key = "crossroad:road"
        text = f"Road ahead. Traffic from the {side}."
        last = self._last.get(key)
        if last is not None and last.text == text:
            return None
        return self._req(t_s, text, "normal", key, DECISION_TTL_S, None, "road")

    def forget(self, key: str) -> None:
        self._last.pop(key, None)
