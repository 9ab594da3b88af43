"""Every scenario builds, renders, and reports sane truth; hazards course distances."""

import pytest

from services.capture.sim import SCENARIOS, Simulator

NAMES = ["corridor", "street", "crowd", "turns", "stops", "crossing", "hazards"]


def test_all_scenarios_registered():
    assert set(NAMES) <= set(SCENARIOS)


@pytest.mark.parametrize("name", NAMES)
def test_scenario_renders_and_camera_is_in_free_space(name):
    sim = Simulator(name, seed=4, duration_s=40.0)
    for t in (2.0, 15.0, 30.0):
        sim.scene.update(t)
        T = sim.pose(t)
        _, depth, labels = sim.renderer.render(T, color=False)
        # The camera is never inside an object: the nearest surface is a few cm away at least.
        assert depth[depth > 0].min() > 0.05
        assert 1.4 < T[2, 3] - sim.walker.sample("ground", t) < 1.8
    assert len(sim.trajectory_tum()) == 40 * 30


def test_layout_changes_with_seed():
    a = Simulator("hazards", seed=1, duration_s=5.0).scene.info["order"]
    b = Simulator("hazards", seed=2, duration_s=5.0).scene.info["order"]
    c = Simulator("hazards", seed=1, duration_s=5.0).scene.info["order"]
    assert a == c and a != b


def test_hazard_ahead_distance_at_stop():
    sim = Simulator("hazards", seed=7, duration_s=120.0)
    stops = [(t, n[len("stopped_at_"):]) for t, n in sim.walker.events if n.startswith("stopped_at_")]
    assert len(stops) >= 5
    for t, hid in stops[:3]:
        sim.scene.update(t + 0.5)
        T = sim.pose(t + 0.5)
        _, _, labels = sim.renderer.render(T, color=False)
        truth = sim._truth(t + 0.5, T, {"front": labels}, [], {})
        h = next(x for x in truth["hazards"] if x["id"] == hid)
        assert h["ahead_m"] is not None and 0.4 < h["ahead_m"] < 1.8
        assert abs(h["bearing_deg"]) < 30
