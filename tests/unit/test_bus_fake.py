import msgpack

from schemas.messages import CameraControl, Header
from wayguide.bus import FakeBus, FakeNetwork, key_matches


def ctrl(seq=0, enable=True):
    return CameraControl(Header(seq, 1, "x"), "left", enable, "test")


def test_key_matching():
    assert key_matches("wayguide/**", "wayguide/wg0/camera/front/color")
    assert key_matches("wayguide/*/camera/*/color", "wayguide/wg0/camera/left/color")
    assert not key_matches("wayguide/*/camera/*/color", "wayguide/wg0/camera/left/info")
    assert key_matches("a/**/b", "a/b")


def test_publish_subscribe_across_buses():
    net = FakeNetwork()
    a, b = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    b.subscribe("camera/control", lambda k, m: got.append((k, m)))
    a.publish("camera/control", ctrl())
    assert got == [("wayguide/wg0/camera/control", ctrl())]


def test_malformed_payloads_counted_not_delivered():
    net = FakeNetwork()
    a, b = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    b.subscribe("camera/control", lambda k, m: got.append(m))
    key = a.key("camera/control")
    a.put_raw(key, b"\x00\x01garbage")
    bad = msgpack.unpackb(ctrl().encode())
    bad["v"] = 7
    a.put_raw(key, msgpack.packb(bad))
    a.publish("camera/control", ctrl(1))
    assert got == [ctrl(1)]
    assert b.stats.decode_errors[key] == 2


def test_handler_exception_does_not_break_delivery():
    net = FakeNetwork()
    a, b = FakeBus("wg0", net), FakeBus("wg0", net)
    seen = []

    def handler(k, m):
        seen.append(m)
        raise RuntimeError("bug")

    b.subscribe("camera/control", handler)
    a.publish("camera/control", ctrl(0))
    a.publish("camera/control", ctrl(1))
    assert len(seen) == 2 and b.stats.callback_errors[a.key("camera/control")] == 2


def test_liveliness_history_and_loss():
    net = FakeNetwork()
    a, b = FakeBus("wg0", net), FakeBus("wg0", net)
    token = a.declare_alive("obstacles")
    events = []
    b.watch_alive(lambda s, alive: events.append((s, alive)))
    assert events == [("obstacles", True)]
    token.undeclare()
    assert events[-1] == ("obstacles", False)


def test_publish_checks_schema_of_key():
    import pytest

    from wayguide.errors import SchemaError

    bus = FakeBus()
    with pytest.raises(SchemaError, match="expected Odometry, got CameraControl"):
        bus.publish("odometry/pose", ctrl())
