"""Vehicles: projection of true boxes, truth fields, crossing scenario timing."""


import numpy as np
import pytest

from services.capture.sim import D455_COLOR, Simulator
from services.capture.sim.traffic import VEHICLE_CLASSES, Road, Vehicle, generate_stream, vehicle_box_px
from services.capture.sim.world import World

R_FLU_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def level_camera_north(z=1.5):
    T = np.eye(4)
    T[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]) @ R_FLU_OPT  # yaw 90 deg
    T[:3, 3] = (0.0, 0.0, z)
    return T


def test_vehicle_box_projects_where_expected():
    v = Vehicle("v", "car", 0, 1, 10.0, 0.0, 10.0, 0.0, 4.5, 1.8, 1.5)
    w = World(0)
    v.build(w)
    v.update(0.0)
    k = D455_COLOR
    box = vehicle_box_px(v, level_camera_north(1.5), k)
    near_y = 10.0 - 0.9
    assert box[0] == pytest.approx(k.cx_px - k.fx_px * 2.25 / near_y, abs=1.5)
    assert box[2] == pytest.approx(k.cx_px + k.fx_px * 2.25 / near_y, abs=1.5)
    assert box[1] == pytest.approx(k.cy_px, abs=1.5)  # roof at camera height
    assert box[3] == pytest.approx(k.cy_px + k.fy_px * 1.5 / near_y, abs=1.5)
    # Moving 10 m/s east: after 3 s it is 30 m to the right, out of the front view.
    assert vehicle_box_px(v, level_camera_north(1.5), k, t_s=3.0) is None
    # Half a second later the box has moved right by the projected 5 m.
    b2 = vehicle_box_px(v, level_camera_north(1.5), k, t_s=0.5)
    assert b2[0] == pytest.approx(k.cx_px + k.fx_px * (5.0 - 2.25) / (near_y + 1.8), abs=1.5)  # far corner
    # Behind the camera: None.
    v2 = Vehicle("b", "car", 0, 1, 0.0, 0.0, -10.0, 0.0, 4.5, 1.8, 1.5)
    assert vehicle_box_px(v2, level_camera_north(1.5), k, t_s=0.0) is None


def test_stream_respects_the_gap_and_classes():
    rng = np.random.default_rng(0)
    road = Road(y_near_m=8.0, lanes=3)
    gap = (20.0, 32.0)
    vs = generate_stream(rng, road, 0.0, -20.0, 120.0, gap, 13.9, 0.4)
    assert len(vs) > 20
    assert {v.cls for v in vs} <= set(VEHICLE_CLASSES)
    for v in vs:
        t_at = -v.x0_m / (v.direction * v.speed_mps)  # centre on the crossing line
        half = (v.length_m / 2 + 2.0) / v.speed_mps
        assert t_at + half <= gap[0] + 1e-6 or t_at - half >= gap[1] - 1e-6
        assert v.direction == road.lane_direction(v.lane)


def test_crossing_truth_and_events():
    sim = Simulator("crossing", seed=3, duration_s=40.0, lanes=2)
    info = sim.scene.info
    events = dict((name, t) for t, name in sim.walker.events)
    assert events["at_kerb"] < events["crossing_start"] < events["far_kerb"]
    # The gap window covers the crossing.
    assert info["gap_s"][0] <= events["crossing_start"] and events["far_kerb"] <= info["gap_s"][1]
    # Find a time a vehicle is right in front (on the crossing line) while the walker waits.
    traffic = sim.scene.traffic
    t_pass = None
    for v in traffic.vehicles:
        t_at = -v.x0_m / (v.direction * v.speed_mps)
        if events["at_kerb"] + 1 < t_at < events["crossing_start"] - 1:
            t_pass, veh = t_at, v
            break
    assert t_pass is not None
    sim.scene.update(t_pass)
    T = sim.pose(t_pass)
    _, _, labels = sim.renderer.render(T)
    side_T = {n: T @ sim.T_front_side[n] for n in ("left", "right")}
    truth = sim._truth(t_pass, T, {"front": labels}, [], side_T)
    entry = next(e for e in truth["vehicles"] if e["id"] == veh.id)
    assert entry["boxes_px"]["front"] is not None
    assert entry["direction"] in ("left_to_right", "right_to_left")
    assert entry["class"] == veh.cls and entry["speed_mps"] == pytest.approx(veh.speed_mps)
    assert entry["time_to_user_s"] is None or entry["time_to_user_s"] < 1.0
    assert entry["occluded"]["front"] is None or 0.0 <= entry["occluded"]["front"] <= 1.0
    vb, ab = entry["visible_boxes_px"]["front"], entry["boxes_px"]["front"]
    if vb is not None:  # the visible part lies inside the amodal box
        assert ab[0] <= vb[0] <= vb[2] <= ab[2] and ab[1] <= vb[1] <= vb[3] <= ab[3]
    # Two seconds earlier it approaches: seen in the side camera it comes from, time to user ~2 s.
    t0 = t_pass - 2.0
    sim.scene.update(t0)
    T0 = sim.pose(t0)
    side0 = {n: T0 @ sim.T_front_side[n] for n in ("left", "right")}
    truth0 = sim._truth(t0, T0, {"front": sim.renderer.render(T0)[2]}, [], side0)
    e0 = next(e for e in truth0["vehicles"] if e["id"] == veh.id)
    cam = "left" if veh.direction > 0 else "right"
    assert e0["boxes_px"][cam] is not None
    assert e0["time_to_user_s"] == pytest.approx(2.0 - veh.length_m / 2 / veh.speed_mps, abs=0.15)
