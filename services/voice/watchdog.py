"""Is each service the user relies on still running? Silence must never be mistaken for "clear".

Pure module, clock injected. A watched service is *up* while its liveliness token is present
and its heartbeat (``<service>/health``) is younger than the timeout; a heartbeat whose state
is "error" or "stopping" counts as down. Liveliness alone sees a frozen process only after the
Zenoh lease (10 s), so the heartbeat timeout is what catches a hang.

:meth:`Watchdog.poll` returns transitions to announce, each once:
``stopped`` (was up, now down), ``back`` (was down, up again) and ``missing`` (never came up
within ``startup_grace_s`` of the watchdog starting). The first up of a service is silent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Literal

from wayguide.node import HEARTBEAT_PERIOD_S, HEARTBEAT_TIMEOUT_FACTOR

#: A heartbeat older than this (4 periods of 0.5 s) means the service froze.
HEARTBEAT_TIMEOUT_S = HEARTBEAT_PERIOD_S * HEARTBEAT_TIMEOUT_FACTOR
#: A heartbeat more than this many periods old is "late": not lost by itself, but lost when another
#: service has just stopped (see Watchdog._sweep_late).
LATE_BEATS = 2
#: A watched service that has not come up this long after start is announced as not running.
STARTUP_GRACE_S = 10.0
DOWN_STATES = ("error", "stopping")

Kind = Literal["stopped", "back", "missing"]


@dataclass
class Transition:
    service: str
    kind: Kind
    reason: str


@dataclass
class _State:
    token: bool = False
    last_beat_s: float | None = None
    beat_period_s: float = HEARTBEAT_PERIOD_S
    health_state: str = "ok"
    health_detail: str = ""
    up: bool | None = None  # None: never seen up yet
    announced_missing: bool = False
    why_down: str = ""
    down_at_s: float | None = None  # when it was declared down: "back" needs a heartbeat after this


@dataclass
class Watchdog:
    services: list[str]
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    startup_grace_s: float = STARTUP_GRACE_S
    clock: Callable[[], float] = time.monotonic
    states: dict[str, _State] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.started_s = self.clock()
        for s in self.services:
            self.states.setdefault(s, _State())

    def on_alive(self, service: str, alive: bool) -> None:
        st = self.states.get(service)
        if st is not None:
            st.token = alive

    def on_health(self, service: str, state: str, detail: str = "", period_s: float | None = None) -> None:
        st = self.states.get(service)
        if st is None:
            return
        st.last_beat_s = self.clock()
        st.health_state, st.health_detail = state, detail
        if period_s:
            st.beat_period_s = period_s

    def _timeout(self, st: _State) -> float:
        # a service that announces a slower heartbeat gets the same number of periods of slack
        return max(self.heartbeat_timeout_s, HEARTBEAT_TIMEOUT_FACTOR * st.beat_period_s)

    def _is_up(self, st: _State, now: float) -> tuple[bool, str]:
        if not st.token:
            return False, "liveliness token gone"
        if st.last_beat_s is None:
            return False, "no heartbeat yet"
        if st.up is False and st.down_at_s is not None and st.last_beat_s < st.down_at_s:
            # Declared down (a cut link sweeps late services down before their own timeout): only a
            # heartbeat sent after that brings it back, or the beat it was swept on would announce a
            # false "back" in the next poll and a second "stopped" at its timeout.
            return False, "no heartbeat since it was lost"
        age = now - st.last_beat_s
        if age > self._timeout(st):
            return False, f"heartbeat missing for {age:.1f} s (timeout {self._timeout(st):.1f} s)"
        if st.health_state in DOWN_STATES:
            return False, f"health {st.health_state}: {st.health_detail}".rstrip(": ")
        return True, ""

    def poll(self) -> list[Transition]:
        now = self.clock()
        out: list[Transition] = []
        for service, st in self.states.items():
            up, why = self._is_up(st, now)
            if st.up is None:
                if up:
                    st.up = True
                elif not st.announced_missing and now - self.started_s >= self.startup_grace_s:
                    st.announced_missing = True
                    st.up, st.why_down, st.down_at_s = False, why, now
                    out.append(Transition(service, "missing", f"not up {self.startup_grace_s:g} s after start: {why}"))
                continue
            if st.up and not up:
                st.up, st.why_down, st.down_at_s = False, why, now
                out.append(Transition(service, "stopped", why))
            elif not st.up and up:
                st.up = True
                out.append(Transition(service, "back", f"up again (was: {st.why_down})"))
        if any(tr.kind == "stopped" for tr in out):
            out += self._sweep_late(now, {tr.service for tr in out})
        return out

    def _sweep_late(self, now: float, done: set[str]) -> list[Transition]:
        """When one service is lost, others whose heartbeat is already late are very likely lost
        to the same cause (a cut link, a crashed belt-pack): report them now, in the same poll, so
        the user hears one sentence at once instead of a second warning queued behind the first."""
        out = []
        for service, st in self.states.items():
            if service in done or not st.up or st.last_beat_s is None:
                continue
            age = now - st.last_beat_s
            if age > LATE_BEATS * st.beat_period_s:
                st.up, st.down_at_s = False, now
                st.why_down = f"heartbeat late ({age:.1f} s) as another service stopped"
                out.append(Transition(service, "stopped", st.why_down))
        return out

    def is_up(self, service: str) -> bool:
        st = self.states.get(service)
        return bool(st and st.up)
