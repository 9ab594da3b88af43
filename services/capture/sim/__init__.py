"""wayguide simulator: analytic scenes, a D455 + webcams ray caster, gait and IMU, traffic.

Public API (other services code against these names)::

    from services.capture.sim import Simulator, SimFrame, SCENARIOS, Intrinsics, D455_COLOR, WEBCAM

    sim = Simulator(scenario="corridor", seed=0, duration_s=60.0, **params)  # params override defaults
    sim.intrinsics        # camera -> Intrinsics as *reported* (imperfect calibration, see below)
    sim.true_intrinsics   # what the renderer really used
    sim.depth_units_m     # 0.001
    for f in sim.frames(side_cameras=("left", "right")):   # or () (default): 30 Hz iterator
        f.seq, f.stamp_ns, f.color_bgr, f.depth_mm, f.imu, f.side, f.truth
    sim.trajectory_tum()  # "t tx ty tz qx qy qz qw" per delivered frame (camera-to-world)

Single test scenes (e.g. a box at a given distance, camera at a given pitch/roll)::

    from services.capture.sim.world import World, Plane, Box, Cylinder
    from services.capture.sim.render import Renderer, DepthNoise, D455_COLOR, look_pose
    w = World(seed=0); w.add(Plane(z_m=0.0)); w.add(Box(center_m=(0, 3, 0.3), size_m=(0.6, 0.4, 0.6)))
    color, depth_m, labels = Renderer(w, D455_COLOR).render(look_pose(0, 0, 1.6, 90, pitch_deg=-20, roll_deg=3))
    depth_mm = DepthNoise(seed=0).apply(depth_m)

Side webcams: ``side_width``/``side_height``/``side_hfov_deg`` (default the paper's 640x480 ~60
deg ``WEBCAM``; e.g. 1920x1080 at 30 deg for a tele lens), reported in their CameraInfo;
``side_render_scale`` < 1 ray-casts them at that fraction and resizes (``render.ScaledRenderer``:
cheap recordings whose side pixels no detector reads); ``wayguide sim --side-cameras right``
renders one side only.

Modules: ``world`` (primitives Plane/Box/Quad/Cylinder, materials, procedural textures,
HazardSpec), ``render`` (Renderer, DepthNoise, Intrinsics), ``motion`` (Walker with gait,
ImuModel), ``traffic`` (Road, Vehicle, VEHICLE_CLASSES, vehicle_box_px, scripted_vehicles), ``scenarios``
(SCENARIOS), ``simulator`` (Simulator, SimFrame), ``cli`` (``wayguide sim``, write_recording).

Frames and conventions
----------------------
World: x east, y north (walking direction at start), z up, walking surface z = 0 (a street is
``curb`` lower). Camera optical frame: x right, y down, z forward. Poses are camera-to-world.
``f.imu``: list of ``(stamp_ns, (ax, ay, az), (gx, gy, gz))`` at 200 Hz with true time in
(previous frame, this frame], specific force incl. gravity (a level camera at rest reads
~(0, -9.81, 0)) and body rate, in the camera optical frame (plus the unreported misalignment).

Truth (``f.truth``)
-------------------
SimTruth fields: ``scenario``, ``position_m``, ``orientation_xyzw``, ``distance_walked_m``
(path length of the walker's body), ``hazards``, ``vehicles``, ``events``; extras:
``true_stamp_ns`` (capture instant; ``stamp_ns`` carries jitter), ``heading_deg`` (walking
direction, CCW from east), ``speed_mps``, ``pitch_deg`` / ``roll_deg`` of the optical axis
(+ up / right side down), ``camera_height_m`` above the local ground.

Hazard entry: ``id, kind (obstacle|drop_off|overhang|wall), subtype (box|pole|person|wall|curb|
stairs|overhang), distance_m`` (forward distance along the walking direction, horizontal, to
the hazard's nearest point), ``range_m`` (horizontal Euclidean distance to it), ``bearing_deg``
(+ right of the walking direction), ``height_m`` (top of obstacles/walls, depth of drop-offs,
bottom of overhangs), ``ahead_m`` (forward distance to the part of the hazard inside the 0.8 m
walking corridor ahead, None if the corridor misses it: the number an obstacle warning should
match), ``in_view`` (>= 30 pixels of it in the front image, occlusion-aware).

Vehicle entry: ``id, class, position_m, velocity_mps, speed_mps, lane`` (0 = nearest the
user), ``direction`` (left_to_right | right_to_left for a user facing the road), ``length_m,
width_m, height_m``, ``boxes_px`` {front, left, right}: amodal true box [x1, y1, x2, y2] clipped to
the image or None (computed for all three cameras, rendered or not), ``occluded`` {camera:
fraction of the vehicle's own silhouette hidden by other things, None when not rendered /
not in view}, ``visible_px``, ``visible_boxes_px`` {camera: box of the pixels actually seen
(occlusion-aware; only for rendered cameras), else None}, ``distance_along_road_m`` (front bumper to the user's crossing
line, > 0 approaching), ``lateral_distance_m``, ``time_to_user_s`` (front bumper reaches the
user's line; None once passed). SimTruth.header.stamp_ns is the true capture instant.

Events: ``stop_start``/``stop_end``, ``turn``, ``at_kerb``, ``crossing_start``, ``far_kerb``,
``stopped_at_<hazard id>`` (hazards course), ``end``.

What is modelled (on by default) and what is not
------------------------------------------------
Modelled: D455 depth noise ~ z^2 (subpixel 0.08, B = 95 mm), spatially correlated; min-z 0.4 m,
max 10 m; left invalid band f*B/z; exact stereo occlusion shadows; flying pixels at edges;
speckle and clustered dropouts; low-return materials (black cars, glass, tyres, asphalt);
grazing-angle dropouts; 1 mm quantisation. Colour: textures (1/f noise with speckles,
bricks, tiles, slabs, asphalt, blank walls), mip-mapped, large-scale variation, light pools,
darkness with auto-gain (more noise), shot + read noise, motion blur from head rotation.
Walker: speed ramps, step bob 4 cm p-p at ~1.9 Hz, sway, surge, head yaw/pitch/roll (slow
random + gait-coupled) about a neck pivot, turns while walking and in place, kerb steps.
IMU: exact derivatives of the trajectory + white noise, turn-on bias and bias random walk,
0.5 deg unreported misalignment. Timing: frame stamp jitter (1 ms RMS), optional frame drops
and IMU clock offset. Calibration: reported fx, fy, cx, cy off by up to 0.7 %.

Not modelled: lens distortion, rolling shutter, auto-exposure dynamics, specular
reflections/shadows (lighting is Lambertian + ambient), sunlight washing out the IR
projector, IMU lever arm, IMU-camera clock drift, realistic car/person shapes (boxes and
cylinders: fine for geometry and tracking, but an object detector trained on real images will
not recognise them), people avoiding the walker (they are placed so they never collide).
"""

from services.capture.sim.render import D455_COLOR, WEBCAM, DepthNoise, Intrinsics, Renderer, look_pose

__all__ = ["Simulator", "SimFrame", "SCENARIOS", "Intrinsics", "D455_COLOR", "WEBCAM", "Renderer", "DepthNoise",
           "look_pose"]


def __getattr__(name):
    # Lazy so that world/render can be imported before (and without) the simulator modules.
    if name in ("Simulator", "SimFrame"):
        from services.capture.sim import simulator

        return getattr(simulator, name)
    if name == "SCENARIOS":
        from services.capture.sim.scenarios import SCENARIOS

        return SCENARIOS
    raise AttributeError(name)
