"""What every service process shares: entry-point error handling, signals, liveliness, heartbeat.

A service's ``main(argv)`` builds its config and calls :func:`run_service` with a ``setup``
function that wires its handlers to the bus. Known errors (``WayguideError``) end as one clear
line and exit code 1; SIGTERM/SIGINT set the stop event so devices close and files flush.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections import deque
from typing import Any, Callable, Generic, TypeVar

from schemas.messages import Header, ServiceHealth
from wayguide.errors import WayguideError

log = logging.getLogger(__name__)

#: Heartbeat period. Liveliness alone sees a frozen process only after Zenoh's 10 s lease, so
#: watchers also time out on a missing heartbeat (HEARTBEAT_TIMEOUT_FACTOR periods). Three
#: periods (1.5 s) lets voice tell the user within 2 s that a service is gone (issue 6), while two
#: beats may still be late on a loaded CPU before anything is said.
HEARTBEAT_PERIOD_S = 0.5
HEARTBEAT_TIMEOUT_FACTOR = 3

T = TypeVar("T")


def now_ns() -> int:
    return time.time_ns()


class StopFlag:
    """Set by SIGTERM/SIGINT (or by code); services poll or wait on it."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def install(self) -> None:
        def handler(signum, _frame) -> None:
            log.info("signal %s: stopping", signal.Signals(signum).name)
            self.event.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self) -> None:
        self.event.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)


class Latest(Generic[T]):
    """A one-slot mailbox: the newest value wins, so a slow consumer never builds a backlog.

    ``overwritten`` counts values replaced before they were taken (frames skipped, by design).
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self._has = False
        self.overwritten = 0

    def put(self, value: T) -> None:
        with self._cond:
            if self._has:
                self.overwritten += 1
            self._value, self._has = value, True
            self._cond.notify()

    def take(self, timeout: float | None = None) -> T | None:
        with self._cond:
            if not self._has:
                self._cond.wait(timeout)
            if not self._has:
                return None
            value, self._value, self._has = self._value, None, False
            return value


class Inbox(Generic[T]):
    """A bounded FIFO for messages that must all be seen (control, IMU); oldest dropped when full."""

    def __init__(self, maxlen: int) -> None:
        self._cond = threading.Condition()
        self._q: deque[T] = deque()
        self.maxlen = maxlen
        self.dropped = 0

    def put(self, value: T) -> None:
        with self._cond:
            if len(self._q) >= self.maxlen:
                self._q.popleft()
                self.dropped += 1
            self._q.append(value)
            self._cond.notify()

    def drain(self) -> list[T]:
        with self._cond:
            items = list(self._q)
            self._q.clear()
            return items

    def get(self, timeout: float | None = None) -> T | None:
        with self._cond:
            if not self._q:
                self._cond.wait(timeout)
            return self._q.popleft() if self._q else None


class Heartbeat:
    """Publishes ServiceHealth every HEARTBEAT_PERIOD_S from a daemon thread."""

    def __init__(self, bus, service: str, counters: Callable[[], dict[str, int]] | None = None) -> None:
        self.bus = bus
        self.service = service
        self.counters = counters or (lambda: {})
        self.state = "ok"
        self.detail = ""
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{service}-heartbeat", daemon=True)

    def set(self, state: str, detail: str = "") -> None:
        if (state, detail) != (self.state, self.detail):
            log.info("%s health: %s %s", self.service, state, detail)
        self.state, self.detail = state, detail

    def beat(self) -> None:
        counters = {k: int(v) for k, v in self.counters().items()}
        counters.update({f"bus_{k}": v for k, v in self.bus.stats.totals().items()})
        msg = ServiceHealth(Header(self._seq, now_ns(), self.service), self.service, self.state,
                            self.detail, counters, HEARTBEAT_PERIOD_S)
        self._seq += 1
        self.bus.publish(f"{self.service}/health", msg)

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_PERIOD_S):
            try:
                self.beat()
            except Exception:  # the heartbeat must outlive a transient bus error; it is logged
                log.exception("%s heartbeat failed", self.service)

    def start(self) -> "Heartbeat":
        self.beat()
        self._thread.start()
        return self

    def stop(self, final_state: str = "stopping") -> None:
        self._stop.set()
        self.state = final_state
        try:
            self.beat()
        except Exception as exc:  # the bus may already be closing
            log.debug("final heartbeat not sent: %s", exc)


def entry_point(main: Callable[[list[str] | None], int | None]) -> Callable[[list[str] | None], int]:
    """Wrap a ``main``: a known error is one line on stderr and exit 1."""

    def wrapped(argv: list[str] | None = None) -> int:
        try:
            rc = main(argv)
            return int(rc or 0)
        except WayguideError as exc:
            logging.getLogger("wayguide").debug("error detail", exc_info=True)
            print(f"wayguide: error: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            return 130

    wrapped.__name__ = getattr(main, "__name__", "main")
    wrapped.__doc__ = main.__doc__
    return wrapped


def header(seq: int, frame_id: str, stamp_ns: int | None = None) -> Header:
    return Header(seq, now_ns() if stamp_ns is None else stamp_ns, frame_id)


def run_forever(stop: StopFlag, tick: Callable[[], Any] | None = None, period_s: float = 0.1) -> None:
    """Block until stopped, calling ``tick`` every period (for watchdogs)."""
    while not stop.wait(period_s):
        if tick is not None:
            tick()
