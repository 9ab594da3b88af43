"""Scheduler rules with an injected clock: no sleeping."""

import pytest

from services.voice.scheduler import Item, Scheduler


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def item(rid, priority="normal", key=None, ttl=5.0, stamp=None, clock=None, text=None, magnitude=None,
         category="test"):
    return Item(rid, text or f"text {rid}", priority, category, key or rid, ttl,
                stamp if stamp is not None else clock.t, magnitude=magnitude)


@pytest.fixture
def clock():
    return Clock()


def outcomes(decisions):
    return [(d.outcome, d.item.request_id) for d in decisions]


def test_priority_order_then_fifo(clock):
    s = Scheduler(clock=clock)
    for rid, pr in [("l", "low"), ("n1", "normal"), ("h", "high"), ("n2", "normal"), ("u", "urgent")]:
        s.submit(item(rid, pr, clock=clock))
        clock.t += 0.01
    order = []
    while True:
        it, _ = s.next()
        if it is None:
            break
        order.append(it.request_id)
    assert order == ["u", "h", "n1", "n2", "l"]


def test_urgent_preempts_what_is_playing_and_lower_does_not(clock):
    s = Scheduler(clock=clock)
    s.submit(item("n", "normal", clock=clock))
    playing, _ = s.next()
    s.start(playing)
    d = s.submit(item("h", "high", clock=clock))
    assert outcomes(d) == [("queued", "h")]  # high waits for the sentence to end
    d = s.submit(item("u", "urgent", clock=clock))
    assert d[-1].outcome == "preempt" and d[-1].victim is playing
    s.interrupt(playing)
    nxt, _ = s.next()
    assert nxt.request_id == "u"


def test_urgent_does_not_preempt_urgent(clock):
    s = Scheduler(clock=clock)
    s.submit(item("u1", "urgent", clock=clock))
    s.start(s.next()[0])
    assert outcomes(s.submit(item("u2", "urgent", clock=clock))) == [("queued", "u2")]


def test_expired_requests_are_dropped(clock):
    s = Scheduler(clock=clock)
    s.submit(item("a", ttl=1.0, clock=clock))
    s.submit(item("b", ttl=10.0, clock=clock))
    clock.t += 2.0
    it, expired = s.next()
    assert it.request_id == "b"
    assert outcomes(expired) == [("expired", "a")]
    # stale on arrival (stamped 3 s ago with a 1 s ttl)
    d = s.submit(item("c", ttl=1.0, stamp=clock.t - 3.0, clock=clock))
    assert outcomes(d) == [("expired", "c")]


def test_sender_clock_ahead_cannot_stretch_ttl(clock):
    s = Scheduler(clock=clock)
    s.submit(item("future", ttl=1.0, stamp=clock.t + 100.0, clock=clock))
    clock.t += 1.5
    it, expired = s.next()
    assert it is None and outcomes(expired) == [("expired", "future")]


def test_cooldown_suppresses_same_key_unless_changed(clock):
    s = Scheduler(cooldown_s=5.0, clock=clock)
    s.submit(item("a1", key="obstacle:ahead", magnitude=3.0, clock=clock))
    a1 = s.next()[0]
    s.start(a1)
    s.finish(a1)
    clock.t += 1.0
    d = s.submit(item("a2", key="obstacle:ahead", magnitude=2.0, clock=clock))
    assert outcomes(d) == [("suppressed", "a2")] and "cooldown" in d[0].reason
    d = s.submit(item("a3", key="obstacle:ahead", magnitude=1.5, clock=clock))  # halved: 3.0 -> 1.5
    assert outcomes(d) == [("queued", "a3")]
    a3 = s.next()[0]
    s.start(a3)
    s.finish(a3)
    clock.t += 5.1  # cooldown over
    assert outcomes(s.submit(item("a4", key="obstacle:ahead", magnitude=1.5, clock=clock))) == [("queued", "a4")]


def test_cooldown_without_magnitude_compares_text_and_priority(clock):
    s = Scheduler(cooldown_s=5.0, clock=clock)
    s.submit(item("w", key="crossing", text="Wait.", priority="normal", clock=clock))
    w = s.next()[0]
    s.start(w)
    s.finish(w)
    assert outcomes(s.submit(item("w2", key="crossing", text="Wait.", clock=clock)))[0][0] == "suppressed"
    assert outcomes(s.submit(item("c", key="crossing", text="Cross now.", clock=clock)))[0][0] == "queued"
    s.next()
    assert outcomes(s.submit(item("w3", key="crossing", text="Wait.", priority="high", clock=clock)))[0][0] == "queued"


def test_same_key_while_playing_is_suppressed(clock):
    s = Scheduler(clock=clock)
    s.submit(item("a", key="k", text="Same.", clock=clock))
    s.start(s.next()[0])
    assert outcomes(s.submit(item("b", key="k", text="Same.", clock=clock)))[0][0] == "suppressed"
    # a new detail of the same category waits its turn ...
    assert outcomes(s.submit(item("c", key="k", text="Different.", clock=clock)))[0][0] == "queued"
    # ... a changed category of the key being said replaces it at once (it is out of date)
    d = s.submit(item("d", key="k", text="Other.", category="other", clock=clock))
    assert outcomes(d) == [("dropped", "c"), ("preempt", "d")] and d[1].victim.request_id == "a"


def test_interrupted_does_not_count_as_said(clock):
    s = Scheduler(cooldown_s=5.0, clock=clock)
    s.submit(item("a", key="k", clock=clock))
    a = s.next()[0]
    s.start(a)
    s.interrupt(a)
    assert outcomes(s.submit(item("a", key="k", clock=clock)))[0][0] == "queued"


def test_newest_per_key_wins(clock):
    s = Scheduler(clock=clock)
    s.submit(item("old", key="k", clock=clock))
    d = s.submit(item("new", key="k", clock=clock))
    assert outcomes(d) == [("dropped", "old"), ("queued", "new")]
    assert len(s) == 1


def test_flood_of_1000_leaves_no_backlog(clock):
    s = Scheduler(max_pending=16, clock=clock)
    accounted = {}
    for i in range(1000):
        for d in s.submit(item(f"r{i}", "low" if i % 2 else "normal", key=f"k{i}", clock=clock)):
            if d.outcome in ("dropped", "expired", "suppressed"):
                accounted[d.item.request_id] = d.outcome
        assert len(s) <= 16
    assert len(s) == 16
    assert len(accounted) == 1000 - 16
    # what is kept is the most urgent (normal ones), and the newest of them
    kept = {it.request_id for it in s.pending.values()}
    assert all(int(r[1:]) % 2 == 0 for r in kept)
    assert kept == {f"r{i}" for i in range(1000 - 32, 1000, 2)}
    # an urgent request after the flood goes first
    s.submit(item("urgent", "urgent", clock=clock))
    assert s.next()[0].request_id == "urgent"


def test_flood_of_one_key_keeps_one(clock):
    s = Scheduler(clock=clock)
    for i in range(1000):
        s.submit(item(f"r{i}", key="same", clock=clock))
    assert len(s) == 1 and s.next()[0].request_id == "r999"


def test_bad_parameters():
    with pytest.raises(ValueError):
        Scheduler(max_pending=0)
    with pytest.raises(ValueError):
        Scheduler(preempt_from="panic")


def test_a_changed_decision_cuts_off_the_one_being_said():
    """"Wait" while "Cross now" is playing cuts it off (and "Cross now" after a "Wait" sentence
    does not queue behind it until its short ttl runs out)."""
    clock = Clock()
    s = Scheduler(clock=clock)
    s.submit(item("cross", "high", key="decision", text="Cross now.", ttl=1.5, clock=clock, category="cross"))
    s.start(s.next()[0])
    d = s.submit(item("wait", "high", key="decision", text="Wait. Car from the right.", clock=clock,
                      category="wait"))
    assert outcomes(d) == [("preempt", "wait")] and d[0].victim.request_id == "cross"
    # a less urgent message of the same key does not cut off a more urgent one
    s2 = Scheduler(clock=clock)
    s2.submit(item("u", "urgent", key="k", text="Go back!", clock=clock))
    s2.start(s2.next()[0])
    assert outcomes(s2.submit(item("h", "high", key="k", text="Wait.", clock=clock, category="wait"))) == [
        ("queued", "h")]


def test_a_suppressed_repeat_still_supersedes_the_older_request_pending_under_its_key(clock):
    """"Cross now" said, then "Wait" queued behind an urgent warning, then the decision is CROSS
    again within the cooldown: the repeat is suppressed and the stale "Wait" must not be said."""
    s = Scheduler(clock=clock)
    s.submit(item("cross1", "high", key="decision", text="Cross now.", clock=clock))
    cross1, _ = s.next()
    s.start(cross1)
    s.finish(cross1)
    s.submit(item("stop", "urgent", key="obstacle", text="Stop!", clock=clock))
    stop, _ = s.next()
    s.start(stop)
    clock.t += 0.5
    assert outcomes(s.submit(item("wait", "high", key="decision", text="Wait. Car.", clock=clock))) == [
        ("queued", "wait")]
    clock.t += 0.5
    d = s.submit(item("cross2", "high", key="decision", text="Cross now.", clock=clock))
    assert outcomes(d) == [("suppressed", "cross2"), ("dropped", "wait")]
    assert len(s) == 0
