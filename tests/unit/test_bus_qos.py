"""The bus's per-key QoS: images may be dropped and go last; safety messages go first, unbatched."""

from __future__ import annotations

import pytest

from schemas.keys import TOPICS, key
from wayguide.bus import DEFAULT_QOS, IMAGE_QOS, SAFETY_QOS, qos_for_key


@pytest.mark.parametrize("suffix", ["camera/front/color", "camera/front/depth", "camera/left/color",
                                    "odometry/dynamic_mask", "obstacles/labels"])
def test_images_are_droppable_and_low_priority(suffix):
    q = qos_for_key(key("wg0", suffix))
    assert q == IMAGE_QOS and q.drop and not q.express


@pytest.mark.parametrize("suffix", ["obstacles/hazards", "voice/request", "voice/event", "crossroad/state"])
def test_what_the_user_hears_is_never_dropped_and_goes_first(suffix):
    q = qos_for_key(key("wg0", suffix))
    assert q == SAFETY_QOS and not q.drop and q.express


@pytest.mark.parametrize("suffix", ["camera/front/imu", "sim/truth", "odometry/pose", "camera/control",
                                    "obstacles/health"])
def test_other_messages_block_rather_than_vanish(suffix):
    assert qos_for_key(key("wg0", suffix)) == DEFAULT_QOS and not DEFAULT_QOS.drop


@pytest.mark.parametrize("suffix", ["camera/front/color", "camera/front/depth", "camera/left/color"])
def test_lossless_images_block_and_still_go_last(suffix):
    # a file replayed unpaced (capture --no-realtime) for a recording or an evaluation: every frame
    q = qos_for_key(key("wg0", suffix), lossless_images=True)
    assert not q.drop and q.priority == IMAGE_QOS.priority and q.express == IMAGE_QOS.express
    assert qos_for_key(key("wg0", "voice/request"), lossless_images=True) == SAFETY_QOS


def test_unknown_key_gets_the_blocking_default():
    assert qos_for_key("wayguide/wg0/no/such/topic") == DEFAULT_QOS
    assert qos_for_key("elsewhere/entirely") == DEFAULT_QOS


def test_safety_outranks_default_outranks_images_in_zenoh():
    zenoh = pytest.importorskip("zenoh")
    # zenoh's priorities: a smaller number is served first on every link
    ranks = [int(getattr(zenoh.Priority, q.priority)) for q in (SAFETY_QOS, DEFAULT_QOS, IMAGE_QOS)]
    assert ranks == sorted(ranks) and len(set(ranks)) == 3, ranks


def test_every_topic_has_a_qos():
    for t in TOPICS:
        assert qos_for_key(key("wg0", t.suffix)) in (IMAGE_QOS, SAFETY_QOS, DEFAULT_QOS)
