from services.voice.watchdog import Watchdog


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def kinds(trs):
    return [(t.service, t.kind) for t in trs]


def up(w, clock, service="obstacles"):
    w.on_alive(service, True)
    w.on_health(service, "ok", "", 0.5)


def test_token_loss_and_return_announced_once_each():
    c = Clock()
    w = Watchdog(["obstacles"], heartbeat_timeout_s=2.0, startup_grace_s=5.0, clock=c)
    up(w, c)
    assert w.poll() == []  # first up is silent
    w.on_alive("obstacles", False)
    assert kinds(w.poll()) == [("obstacles", "stopped")]
    assert w.poll() == []  # once
    c.t += 1.0
    up(w, c)
    assert kinds(w.poll()) == [("obstacles", "back")]
    assert w.poll() == []


def test_frozen_service_caught_by_heartbeat_timeout():
    c = Clock()
    w = Watchdog(["obstacles"], heartbeat_timeout_s=2.0, clock=c)
    up(w, c)
    w.poll()
    c.t += 1.9
    assert w.poll() == []
    c.t += 0.2  # token still there, heartbeat 2.1 s old
    trs = w.poll()
    assert kinds(trs) == [("obstacles", "stopped")] and "heartbeat" in trs[0].reason
    w.on_health("obstacles", "ok", "", 0.5)
    assert kinds(w.poll()) == [("obstacles", "back")]


def test_error_health_counts_as_down():
    c = Clock()
    w = Watchdog(["crossroad"], clock=c)
    up(w, c, "crossroad")
    w.poll()
    w.on_health("crossroad", "error", "model missing", 0.5)
    trs = w.poll()
    assert kinds(trs) == [("crossroad", "stopped")] and "model missing" in trs[0].reason


def test_never_started_is_announced_after_grace():
    c = Clock()
    w = Watchdog(["obstacles", "odometry"], startup_grace_s=5.0, clock=c)
    up(w, c, "odometry")
    c.t += 4.0
    w.on_health("odometry", "ok", "", 0.5)
    assert w.poll() == []
    c.t += 1.5
    w.on_health("odometry", "ok", "", 0.5)
    assert kinds(w.poll()) == [("obstacles", "missing")]
    assert w.poll() == []
    up(w, c)
    assert kinds(w.poll()) == [("obstacles", "back")]


def test_unwatched_services_are_ignored():
    c = Clock()
    w = Watchdog(["obstacles"], clock=c)
    w.on_alive("recorder", True)
    w.on_health("recorder", "ok")
    assert "recorder" not in w.states


def _cut_link(now: list[float]) -> Watchdog:
    """Two services up; at 1.6 s obstacles' beat is 1.6 s old (timed out), crossroad's 1.2 s (late,
    not timed out): a cut link, as the voice node sees it."""
    w = Watchdog(["obstacles", "crossroad"], heartbeat_timeout_s=1.5, clock=lambda: now[0])
    for s in ("obstacles", "crossroad"):
        w.on_alive(s, True)
    w.on_health("obstacles", "ok")
    now[0] = 0.4
    w.on_health("crossroad", "ok")
    assert w.poll() == []
    now[0] = 1.6
    return w


def test_services_lost_together_are_reported_in_one_poll():
    """A cut link: one heartbeat times out while the other's is already late -> both at once."""
    now = [0.0]
    w = _cut_link(now)
    assert {(t.service, t.kind) for t in w.poll()} == {("obstacles", "stopped"), ("crossroad", "stopped")}


def test_a_late_beat_alone_is_not_a_loss():
    from services.voice.watchdog import Watchdog

    now = [0.0]
    w = Watchdog(["obstacles", "crossroad"], heartbeat_timeout_s=1.5, clock=lambda: now[0])
    for s in ("obstacles", "crossroad"):
        w.on_alive(s, True)
        w.on_health(s, "ok")
    assert w.poll() == []
    now[0] = 1.2
    w.on_health("obstacles", "ok")
    assert w.poll() == []  # crossroad is late (1.2 s) but nothing else stopped: no warning


def test_a_service_swept_down_comes_back_only_with_a_new_beat():
    """A cut link sweeps a late service down with the one that timed out. Its old beat is still
    younger than its own timeout: that must not announce a false "back" while the link is cut,
    nor a second "stopped" at the timeout (heard in the compose replay: "Warning: obstacle
    detection and distance tracking stopped" said twice)."""
    now = [0.0]
    w = _cut_link(now)
    assert {(t.service, t.kind) for t in w.poll()} == {("obstacles", "stopped"), ("crossroad", "stopped")}
    for now[0] in (1.7, 1.8, 2.0, 3.0, 6.0):  # no beat comes while the link is cut
        assert w.poll() == [], now[0]
    now[0] = 6.1  # the link is back: one beat each
    w.on_health("crossroad", "ok")
    assert kinds(w.poll()) == [("crossroad", "back")]
    w.on_health("obstacles", "ok")
    assert kinds(w.poll()) == [("obstacles", "back")]
    assert w.poll() == []
