"""Method 2's tracks over many frames: flow refined against the keyframe, points carried across keyframes."""

import itertools
import math

import numpy as np
import pytest

from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.flow import FlowOdometry, depth_sigma_m, prefilter, project, to_gray
from wayguide.errors import ConfigError
from services.odometry.synth import Plane, Scene, default_intrinsics, room

FRAME_NS = 33_333_333
#: The refinement off, and on with none of its gates: what each test names, whatever the defaults.
OFF = OdometryConfig(keyframe_tracking=False)


def _kt(**fields) -> OdometryConfig:
    """keyframe_tracking on with only the named gates set (each other gate 0, i.e. not applied), and
    any other fields as given."""
    base = dict(keyframe_tracking=True, keyframe_tracking_within_m=0.0, keyframe_tracking_max_scale=0.0,
                keyframe_tracking_max_speed_mps=0.0)
    return OdometryConfig(**{**base, **fields})


@pytest.fixture(scope="module")
def slow_walk():
    """60 frames of a slow shuffle (5 mm per frame, 0.15 m/s, turning 0.02 deg per frame) down a corridor."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3, front_m=30.0), intr)
    truth = [se3.make(se3.exp_so3([0.0, math.radians(0.02 * i), 0.0]), [0.0, 0.0, 0.005 * i]) for i in range(60)]
    return intr, [scene.render(T) for T in truth], truth


def _chain(intr, frames, cfg):
    fo = FlowOdometry(intr, cfg)
    T = np.eye(4)
    for i, (c, d) in enumerate(frames):
        r = fo.step(c, d, i * FRAME_NS)
        assert r.ok
        if i:
            T = T @ r.T_prev_cur
    return fo, T


def test_slow_walk_is_not_shortened_by_chained_flow(slow_walk):
    # flows of a fraction of a pixel per frame, chained: their errors add up (measured: 4.3 cm
    # short of 0.30 m). Refined against the keyframe's patch: 0.3 cm
    intr, frames, truth = slow_walk
    errs = {}
    for kt in (False, True):
        _, T = _chain(intr, frames, _kt() if kt else OFF)
        errs[kt] = se3.relative_error(np.eye(4), T, np.eye(4), truth[-1])
    (t_chained, _), (t_kf, r_kf) = errs[False], errs[True]
    assert t_kf < 0.01 and r_kf < 0.1  # under 1 cm of 0.30 m
    assert t_kf < t_chained / 3


def _stand_looking_round():
    """90 frames of a walker standing and looking round: the head turns +-6 deg and nods +-3 deg,
    the body sways a few mm."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3, front_m=30.0), intr)
    truth = [se3.make(se3.exp_so3([math.radians(3 * math.sin(2 * math.pi * i / 45)),
                                   math.radians(6 * math.sin(2 * math.pi * i / 60)), 0.0]),
                      [0.003 * math.sin(i / 7), 0.0, 0.002 * math.sin(i / 11)]) for i in range(90)]
    return intr, [scene.render(T) for T in truth], truth


def test_keyframe_tracking_within_a_distance_refines_while_standing_and_not_beyond(slow_walk):
    # standing, the camera never leaves its keyframe's place: the gated refinement is the
    # ungated one, and it halves the chained flow's heading drift (measured 0.050 -> 0.023 deg)
    intr, frames, truth = _stand_looking_round()
    rot = {}
    for name, cfg in (("off", OFF),
                      ("everywhere", _kt()),
                      ("within", _kt(keyframe_tracking_within_m=0.10)),
                      ("same scale", _kt(keyframe_tracking_max_scale=0.01)),
                      ("slow", _kt(keyframe_tracking_max_speed_mps=0.3)),
                      ("never", _kt(keyframe_tracking_within_m=1e-4))):
        fo, T = _chain(intr, frames, cfg)
        assert fo.keyframes == 1
        rot[name] = se3.relative_error(np.eye(4), T, np.eye(4), truth[-1])[1]
    # (the head's turns change the points' depth off the image's centre, not their range: every
    # patch keeps its scale)
    assert rot["within"] == rot["everywhere"] == rot["same scale"] == rot["slow"]
    assert rot["within"] < rot["off"] / 1.5
    assert rot["never"] == rot["off"]  # nearer than any frame gets: not refined at all
    # the slow walk goes 0.30 m from its keyframe: refined only for its first 0.10 m
    intr, frames, truth = slow_walk
    ends = [_chain(intr, frames, _kt(keyframe_tracking_within_m=w))[1]
            for w in (0.0, 0.10, 1.0)]
    assert not np.allclose(ends[0], ends[1]) and np.array_equal(ends[0], ends[2])
    # ... at 0.15 m/s: refined below 0.3 m/s, not below 0.1
    by_speed = [_chain(intr, frames, _kt(keyframe_tracking_max_speed_mps=v))[1]
                for v in (0.3, 0.1)]
    assert np.array_equal(by_speed[0], ends[0])
    off = _chain(intr, frames, OFF)[1]
    assert np.array_equal(by_speed[1], off)


def test_keyframe_tracking_refines_only_the_patches_seen_at_their_keyframe_scale(slow_walk):
    intr, frames, truth = slow_walk
    fo, _ = _chain(intr, frames[:12], _kt(keyframe_tracking_max_scale=0.01))
    # 11 frames on, 5.5 cm from the keyframe: the near points' patches have grown past 1 %, the far ones not
    r_kf = np.linalg.norm(fo.kf_P, axis=1)
    T_prev_kf = se3.inv(fo.T_kf_prev)
    r_prev = np.linalg.norm(fo.kf_P @ T_prev_kf[:3, :3].T + T_prev_kf[:3, 3], axis=1)
    same = fo._patch_scale_unchanged()
    assert np.array_equal(same, np.abs(r_kf / r_prev - 1) < 0.01)
    assert 0 < same.sum() < len(same)
    assert r_kf[~same].max() < np.median(r_kf[same])  # those left out are near


def test_keyframe_tracking_gates_are_checked():
    with pytest.raises(ConfigError, match="keyframe_tracking_within_m: expected >= 0"):
        OdometryConfig(keyframe_tracking_within_m=-0.1).validate()
    with pytest.raises(ConfigError, match="keyframe_tracking_max_scale: expected 0 <= share < 1"):
        OdometryConfig(keyframe_tracking_max_scale=1.5).validate()
    with pytest.raises(ConfigError, match="keyframe_tracking_max_speed_mps: expected >= 0"):
        OdometryConfig(keyframe_tracking_max_speed_mps=-1.0).validate()


def test_carried_points_are_fused_and_a_point_that_moved_starts_again(slow_walk):
    intr, frames, truth = slow_walk
    fo = FlowOdometry(intr, _kt(carry_points=True, self_calibrate=False))
    for i in range(10):
        c, d = frames[i]
        assert fo.step(c, d, i * FRAME_NS).ok
    # one point's keyframe depth is 0.5 m off: a body that moved since (or a track that slid)
    fo.kf_P[0] *= (fo.kf_P[0, 2] + 0.5) / fo.kf_P[0, 2]
    n = len(fo.tracks)
    c, d = frames[10]
    assert fo.step(c, d, 10 * FRAME_NS).ok
    n_tracked = len(fo.tracks)
    assert fo.keyframes == 1
    fo._new_keyframe(to_gray(c), d, 10 * FRAME_NS, np.zeros((0, 2), np.float32), carry=True)
    assert n_tracked <= n and len(fo.tracks) >= n_tracked
    carried = slice(0, n_tracked)
    P, sig = fo.kf_P[carried], fo.kf_sigma[carried]
    # every carried point is where this frame's depth puts it (the moved one too: started again)
    # (clipped: a track at row 239.6 rounds off the 240-row image)
    u = np.clip(np.round(fo.tracks[carried, 0]).astype(int), 0, d.shape[1] - 1)
    v = np.clip(np.round(fo.tracks[carried, 1]).astype(int), 0, d.shape[0] - 1)
    assert np.all(np.abs(P[:, 2] - d[v, u]) < 3 * depth_sigma_m(d[v, u]) + 0.01)
    # fused with the first keyframe's depth: less noise than one measurement, down to the floor
    assert np.median(sig / depth_sigma_m(P[:, 2])) < 0.8



def _turning_room():
    """4 frames of a room turning 1 deg and moving 1 cm per frame: (intrinsics, truth, frames,
    the gyro's rotation of each step)."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3), intr)
    truth = [se3.make(se3.exp_so3([0.0, math.radians(1.0 * i), 0.0]), [0.0, 0.0, 0.01 * i]) for i in range(4)]
    return intr, truth, [scene.render(T) for T in truth], truth[0][:3, :3].T @ truth[1][:3, :3]


def test_gyro_gate_refuses_tracks_that_turn_off_the_gyro():
    # the view turns 1 deg per frame. With the gyro saying so the steps pass; with the gyro saying
    # "no turn", what the tracks see turning is not the world (a body moving past close by, which
    # the slow corridor walk showed: services/odometry/README.md) and no second consensus of them
    # turns with the gyro: refused, and said why
    intr, truth, frames, R_gyro = _turning_room()
    for gyro, should_pass in ((R_gyro, True), (np.eye(3), False)):
        for gate in (False, True):
            fo = FlowOdometry(intr, OdometryConfig(gyro_gate=gate))
            for i, (c, d) in enumerate(frames):
                r = fo.step(c, d, i * FRAME_NS, R_prev_cur_gyro=gyro)
                if i == 0:
                    continue
                if should_pass or not gate:
                    assert r.ok and not r.moving_body
                    t_err, r_err = se3.relative_error(np.eye(4), r.T_prev_cur, truth[i - 1], truth[i])
                    assert t_err < 0.003 and r_err < 0.05
                else:
                    assert not r.ok and r.moving_body and "off the gyro" in r.reason
            # the walk's count of refused consensuses (what tells the benchmark whether an option
            # of the gate's fallback could have changed a walk at all)
            refused = gate and not should_pass
            assert fo.gate_refused == (len(frames) - 1 if refused else 0) and fo.gate_recovered == 0


def test_prefilter_takes_out_what_aliases_and_keeps_what_flow_tracks():
    # flow on an under-sampled image is biased toward whole-pixel motion (config.py,
    # track_prefilter_sigma_px): the prefilter must take the content at the Nyquist frequency
    # out and leave the texture a 15-px window tracks
    cols = np.arange(64)
    nyquist = np.tile(np.where(cols % 2 == 0, 228, 28).astype(np.uint8), (48, 1))
    slow = np.tile((128 + 100 * np.sin(2 * np.pi * cols / 32)).astype(np.uint8), (48, 1))
    f_nyq = prefilter(nyquist, 1.0)[:, 8:-8].astype(float)
    f_slow = prefilter(slow, 1.0)[:, 8:-8].astype(float)
    assert np.ptp(f_nyq) <= 0.02 * 200 + 1  # 1.4 % of its contrast left (+ rounding to grey levels)
    amp = np.ptp(f_slow) / np.ptp(slow[:, 8:-8].astype(float))
    assert amp > 0.95
    assert prefilter(slow, 0.0) is slow  # 0 = off, the image itself


def test_prefilter_setting_is_checked():
    with pytest.raises(ConfigError, match="track_prefilter_sigma_px"):
        OdometryConfig(track_prefilter_sigma_px=-1.0).validate()
    with pytest.raises(ConfigError, match="expected 0 <= sigma"):
        OdometryConfig(track_prefilter_sigma_px=10.0).validate()


def _noisy_walk(n_frames: int, seed: int = 5):
    """A walk down the room, 2 cm per frame, with depth noise of the odometry's own model."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3, front_m=30.0), intr)
    rng = np.random.default_rng(seed)
    truth = [se3.make(np.eye(3), [0.0, 0.0, 0.02 * i]) for i in range(n_frames)]
    frames = []
    for T in truth:
        c, d = scene.render(T)
        noisy = np.where(d > 0, d + rng.standard_normal(d.shape).astype(np.float32) * depth_sigma_m(d).astype(np.float32), 0)
        frames.append((c, noisy.astype(np.float32), d))
    return intr, frames


def test_track_depth_fused_over_the_keyframe_frames_is_closer_to_the_truth():
    # each frame measures the depth at every track again: by the end of a keyframe each point's
    # depth averages those measurements, so the noise that once turned into pose error shrinks
    intr, frames = _noisy_walk(12)
    errs = {}
    for fuse in (False, True):
        fo = FlowOdometry(intr, OdometryConfig(fuse_track_depth=fuse, self_calibrate=False))
        for i, (c, d, _) in enumerate(frames):
            assert fo.step(c, d, i * FRAME_NS).ok
        assert fo.keyframes == 1  # all frames on the first keyframe
        d0 = frames[0][2]
        u = np.clip(np.round(fo.kf_uv[:, 0]).astype(int), 0, d0.shape[1] - 1)
        v = np.clip(np.round(fo.kf_uv[:, 1]).astype(int), 0, d0.shape[0] - 1)
        errs[fuse] = float(np.sqrt(np.mean((fo.kf_P[:, 2] - d0[v, u]) ** 2)))
        if fuse:
            # the noise each point carries fell, but not below the floor
            ratio = fo.kf_sigma / fo.kf_sigma0
            assert np.median(ratio) < 0.8 and ratio.min() >= 0.5 - 1e-9
    assert errs[True] < errs[False] / 1.5


def test_a_depth_that_disagrees_with_the_point_is_not_fused():
    intr, frames = _noisy_walk(3)
    fo = FlowOdometry(intr, OdometryConfig(fuse_track_depth=True, self_calibrate=False))
    for i in range(2):
        c, d, _ = frames[i]
        assert fo.step(c, d, i * FRAME_NS).ok
    P0, s0 = fo.kf_P.copy(), fo.kf_sigma.copy()
    idx = np.arange(len(P0))
    # the depth now puts every point 1 m farther than it is (a body in front of it moved away)
    z_far = fo.kf_P[:, 2] + 1.0
    fo._fuse_depth(idx, project(fo.kf_P, intr), z_far, depth_sigma_m(z_far), np.eye(4))
    assert np.allclose(fo.kf_P, P0) and np.allclose(fo.kf_sigma, s0)
    # ... and a consistent one is
    fo._fuse_depth(idx, project(fo.kf_P, intr), fo.kf_P[:, 2] + 0.001, depth_sigma_m(fo.kf_P[:, 2]), np.eye(4))
    assert np.all(fo.kf_sigma < s0)



def test_joint_keyframe_depth_settings_are_checked():
    with pytest.raises(ConfigError, match="joint_keyframe_depth needs ref_depth_noise"):
        OdometryConfig(joint_keyframe_depth=True, ref_depth_noise=False).validate()
    with pytest.raises(ConfigError, match="track_sigma_px > 0"):
        OdometryConfig(track_sigma_px=0.0).validate()
    with pytest.raises(ConfigError, match="depth_noise_scale > 0"):
        OdometryConfig(depth_noise_scale=-1.0).validate()


def test_joint_keyframe_depth_walks_the_noisy_room_as_far_as_the_truth():
    # the option through the whole flow step (RANSAC, the speed gate, the refinement): the noisy
    # walk's 0.22 m within 1 cm, and each step solved differently from the marginalised form
    intr, frames = _noisy_walk(12)
    ends = {}
    for joint in (False, True):
        cfg = OdometryConfig(joint_keyframe_depth=joint, track_sigma_px=0.5, depth_noise_scale=1.0, self_calibrate=False)
        fo, T = _chain(intr, [(c, d) for c, d, _ in frames], cfg)
        ends[joint] = T
        assert abs(T[2, 3] - 0.02 * (len(frames) - 1)) < 0.01, T[:3, 3]
    assert not np.allclose(ends[False], ends[True], atol=1e-9)


def test_gyro_rotation_consensus_takes_the_gyro_rotation_when_the_tracks_turn_off_it():
    # the tracks' consensus turns 1 deg per frame and the gyro says "no turn": with the option (on
    # by default) the consensus is sought again with the gyro's rotation, but no step was solved
    # before to tell the world's translation from a body's, so the step is refused as without it;
    # with the gyro agreeing the steps pass either way
    intr, _, frames, R_gyro = _turning_room()
    for (gyro, should_pass), consensus in itertools.product(((R_gyro, True), (np.eye(3), False)), (False, True)):
        fo = FlowOdometry(intr, OdometryConfig(gyro_rotation_consensus=consensus))
        for i, (c, d) in enumerate(frames):
            r = fo.step(c, d, i * FRAME_NS, R_prev_cur_gyro=gyro)
            if i == 0:
                continue
            if should_pass:
                assert r.ok and not r.moving_body
            else:
                assert not r.ok and r.moving_body and "off the gyro" in r.reason


def test_a_step_continues_the_last_one_within_a_walkers_change_of_velocity():
    # the check gyro_rotation_consensus judges a consensus by: a person coming towards the walker
    # at 1 m/s makes the step ~3 cm per frame longer; the head changes its velocity by ~0.1 m/s
    intr = default_intrinsics(320, 240)
    fo = FlowOdometry(intr, OdometryConfig(gyro_rotation_consensus=True))
    dt_s = FRAME_NS * 1e-9
    fo.prev_stamp_ns = 10 * FRAME_NS
    fo.last_step_t, fo.last_step_dt_s, fo.last_step_ns = np.array([0.0, 0.0, 0.037]), dt_s, 10 * FRAME_NS
    T_cur_kf = lambda tz: se3.inv(se3.make(np.eye(3), [0.0, 0.0, tz]))  # noqa: E731 (keyframe = previous frame)
    assert fo._continues_last_step(T_cur_kf(0.040), dt_s) is True
    assert fo._continues_last_step(T_cur_kf(0.070), dt_s) is False
    fo.last_step_ns = 0  # a last step 0.33 s old says nothing of this one
    assert fo._continues_last_step(T_cur_kf(0.040), dt_s) is None


def _followed_person_walk(n_frames: int):
    """The walker 1.6 m behind a person going the same way at the same speed (stops 10's case):
    a textured board, 0.6 x 1.2 m (~13 % of the image), that moves with the camera."""
    intr = default_intrinsics(320, 240)
    step_m = 0.02
    person = Plane((0.0, 0.0, -1.0), -1.6, 77, speed_mps=(0.0, 0.0, step_m * 1e9 / FRAME_NS),
                   extent=(-1.0, 0.2, -0.3, 0.3))
    scene = Scene(room(seed=3, front_m=30.0) + [person], intr)
    truth = [se3.make(se3.exp_so3([0.0, math.radians(0.1 * math.sin(i / 5)), 0.0]), [0.0, 0.0, step_m * i])
             for i in range(n_frames)]
    return intr, truth, [scene.render(T, t_s=i * FRAME_NS * 1e-9) for i, T in enumerate(truth)]


def test_new_keyframes_take_fewer_corners_on_a_followed_person_once_refused():
    # the person's points agree with the world's motion for a frame or two, then are refused as
    # they break off it; with skip_refused_cells the next keyframes take no corners where they
    # were refused, so fewer on the person; without it, each keyframe takes as many as the first
    intr, truth, frames = _followed_person_walk(60)
    share = {}
    for skip in (False, True):
        fo = FlowOdometry(intr, OdometryConfig(skip_refused_cells=skip))
        share[skip] = []
        for i, (c, d) in enumerate(frames):
            kf = fo.keyframes
            R = truth[i - 1][:3, :3].T @ truth[i][:3, :3] if i else None
            assert fo.step(c, d, i * FRAME_NS, R_prev_cur_gyro=R).ok
            if fo.keyframes > kf:  # the person is the only surface 1.6 m ahead
                share[skip].append(float(np.mean(np.abs(fo.kf_P[:, 2] - 1.6) < 0.05)))
        assert (fo.cells_skipped_keyframes > 0) == skip
    assert len(share[True]) >= 2 and len(share[False]) >= 2
    assert min(share[False]) > 0.08 and share[True][0] > 0.08  # the first keyframe cannot know
    assert max(share[True][1:]) < 0.7 * min(share[False][1:]), share


def test_a_cell_is_a_bodys_only_where_most_of_its_tracks_were_refused_and_moved_one_way():
    intr = default_intrinsics(320, 240)  # 8 x 6 cells of 40 px
    fo = FlowOdometry(intr, OdometryConfig(skip_refused_cells=True))
    rng = np.random.default_rng(0)
    kept = rng.uniform([0, 0], [320, 240], (600, 2))  # ~12 per cell
    cell = lambda row, col: np.all((kept >= [40 * col, 40 * row]) & (kept < [40 * col + 40, 40 * row + 40]), axis=1)  # noqa: E731
    kept = kept[~(cell(2, 4) | cell(3, 2) | cell(0, 3) | cell(3, 5))]
    pts_in = lambda row, col, n: rng.uniform([40 * col, 40 * row], [40 * col + 40, 40 * row + 40], (n, 2))  # noqa: E731
    one_way = lambda n: np.array([3.0, 1.0]) + 0.3 * rng.standard_normal((n, 2))  # noqa: E731
    every_way = lambda n: 3.0 * rng.standard_normal((n, 2))  # noqa: E731
    deeper = lambda n: 5.0 + rng.standard_normal(n)  # noqa: E731  (sigmas: a body walking away)
    as_posed = lambda n: rng.standard_normal(n)  # noqa: E731  (the pose's depth, within the noise)
    # stray outliers among inliers: one here, two there
    fo._mark_refused_cells(np.array([[100.0, 100.0], [210.0, 50.0], [215.0, 55.0]]), one_way(3), deeper(3), kept,
                           (240, 320), 0)
    assert not fo.refused_until_ns.any()
    # a body's points break off a few at a time, counted since the keyframe: in cell (2, 4) they
    # go one way and their depth is off the pose's; in (3, 2) they go every way (tracking
    # errors); in (3, 5) one way but with the pose's depth (a static surface's tracks that slid);
    # in (0, 3) like the body, but at the image's edge, where flow's window is cut
    for _ in range(3):
        for (row, col), offsets, depth in (((2, 4), one_way, deeper), ((3, 2), every_way, deeper),
                                           ((3, 5), one_way, as_posed), ((0, 3), one_way, deeper)):
            fo._mark_refused_cells(pts_in(row, col, 3), offsets(3), depth(3), kept, (240, 320), 0)
    assert np.argwhere(fo.refused_until_ns > 0).tolist() == [[2, 4]]
    gray = to_gray(_followed_person_walk(1)[2][0][0])
    depth = np.full((240, 320), 3.0, np.float32)
    inside = lambda pts: np.all((pts >= [160, 80]) & (pts < [200, 120]), axis=1)  # noqa: E731
    assert not inside(fo._detect(gray, depth, np.zeros((0, 2)), stamp_ns=1)).any()
    # the hold is over: corners are taken there again
    after_ns = int(1.01e9)
    assert inside(fo._detect(gray, depth, np.zeros((0, 2)), stamp_ns=after_ns)).any()
    # a new keyframe starts the count again
    fo._new_keyframe(gray, depth, after_ns, np.zeros((0, 2), np.float32))
    assert not fo.refused_since_kf.any() and not fo.refused_offset_px.any() and not fo.refused_depth_sigmas.any()


def test_refused_cells_on_an_image_of_partial_cells_and_after_a_change_of_size():
    # 330 x 250: the last column and row of cells are 10 px wide, so the cells before them reach
    # into the edge's band too and are not marked; marks of one size are not applied to another
    intr = default_intrinsics(330, 250)
    fo = FlowOdometry(intr, OdometryConfig(skip_refused_cells=True))
    rng = np.random.default_rng(1)
    one_way = np.array([3.0, 1.0]) + 0.3 * rng.standard_normal((6, 2))
    deeper = 5.0 + rng.standard_normal(6)
    for x0, y0 in ((280, 120), (120, 80)):  # cell (3, 7) reaches 320 px, within 40 px of 330
        fo._mark_refused_cells(rng.uniform([x0, y0], [x0 + 40, y0 + 40], (6, 2)), one_way, deeper, np.zeros((0, 2)),
                               (250, 330), 0)
    assert np.argwhere(fo.refused_until_ns > 0).tolist() == [[2, 3]]
    gray = to_gray(_followed_person_walk(1)[2][0][0])
    depth = np.full((240, 320), 3.0, np.float32)
    fo._detect(gray, depth, np.zeros((0, 2)), stamp_ns=1)  # a 320 x 240 image: the 330 x 250 marks left out
    assert fo.cells_skipped_keyframes == 0


def test_a_keyframe_made_by_a_flow_step_anchors_only_its_inliers_with_keyframe_keeps_inliers():
    # the step that ends a keyframe refuses the person's tracks that broke off the world's motion;
    # off, the new keyframe anchors them again with everything flow followed; on, only the inliers
    intr, truth, frames = _followed_person_walk(60)
    refused_kept = {}
    for inliers_only in (False, True):
        fo = FlowOdometry(intr, OdometryConfig(keyframe_keeps_inliers=inliers_only))
        anchored = []
        new_keyframe = fo._new_keyframe
        fo._new_keyframe = lambda gray, depth, stamp_ns, keep, carry=False, **kw: (
            anchored.append(np.asarray(keep).reshape(-1, 2).copy()), new_keyframe(gray, depth, stamp_ns, keep, carry, **kw))
        refused_kept[inliers_only] = 0
        for i, (c, d) in enumerate(frames):
            R = truth[i - 1][:3, :3].T @ truth[i][:3, :3] if i else None
            n_kf = len(anchored)
            res = fo.step(c, d, i * FRAME_NS, R_prev_cur_gyro=R)
            assert res.ok
            if len(anchored) > n_kf and res.source == "flow" and len(res.outlier_pts) and len(anchored[-1]):
                gap = np.linalg.norm(anchored[-1][:, None] - res.outlier_pts[None], axis=2).min(axis=0)
                refused_kept[inliers_only] += int(np.sum(gap < 1e-3))
    assert refused_kept[False] > 0 and refused_kept[True] == 0, refused_kept


def test_refused_cell_offset_size_test_leaves_out_offsets_just_past_ransacs_threshold():
    # a body's refused tracks lie well past RANSAC's threshold (2 px); a static surface's, refused
    # for their tracking error, just past it: with the ratio 1.5 only offsets averaging 3 px or
    # more mark a cell; without it (0) both do
    intr = default_intrinsics(320, 240)
    rng = np.random.default_rng(2)
    deeper = 5.0 + rng.standard_normal(6)
    marked = {}
    for ratio in (0.0, 1.5):
        fo = FlowOdometry(intr, OdometryConfig(skip_refused_cells=True, ransac_reproj_px=2.0,
                                               refused_cell_min_offset_ratio=ratio))
        for (x0, y0), offset_px in (((120, 80), (4.0, 1.0)), ((200, 120), (2.2, 0.4))):
            off = np.array(offset_px) + 0.1 * rng.standard_normal((6, 2))
            fo._mark_refused_cells(rng.uniform([x0, y0], [x0 + 40, y0 + 40], (6, 2)), off, deeper, np.zeros((0, 2)),
                                   (240, 320), 0)
        marked[ratio] = np.argwhere(fo.refused_until_ns > 0).tolist()
    assert marked[0.0] == [[2, 3], [3, 5]] and marked[1.5] == [[2, 3]], marked
    with pytest.raises(ConfigError, match="refused_cell_min_offset_ratio"):
        OdometryConfig(refused_cell_min_offset_ratio=-1.0).validate()


@pytest.fixture(scope="module")
def look_around():
    """A walker standing in the room and looking around: the head turns 25 deg each way and
    back (2 s a swing) and sways 1 cm, with depth noise of the odometry's own model. The gyro's
    rotation is the truth's."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3, front_m=12.0), intr)
    rng = np.random.default_rng(5)
    period = 80
    truth = [se3.make(se3.exp_so3([0.0, math.radians(25) * math.sin(2 * math.pi * i / period), 0.0]),
                      [0.01 * math.sin(i / 13), 0.0, 0.0]) for i in range(2 * period + 1)]
    frames = []
    for T in truth:
        c, d = scene.render(T)
        noisy = np.where(d > 0, d + rng.standard_normal(d.shape).astype(np.float32) * depth_sigma_m(d).astype(np.float32), 0)
        frames.append((c, noisy.astype(np.float32)))
    return intr, frames, truth


def _stand(intr, frames, truth, cfg, spoil=None):
    fo = FlowOdometry(intr, cfg)
    T = np.eye(4)
    for i, (c, d) in enumerate(frames):
        if spoil is not None and i == spoil[0]:
            spoil[1](fo)
        r = fo.step(c, d, i * FRAME_NS, truth[i - 1][:3, :3].T @ truth[i][:3, :3] if i else None)
        assert r.ok, r.reason
        if i:
            T = T @ r.T_prev_cur
    return fo, se3.relative_error(np.eye(4), T, np.eye(4), truth[-1])


def test_a_stands_keyframes_are_taken_again_and_its_heading_error_does_not_add_up(look_around):
    # each new keyframe adds its pose error to the chain; looking back at a view an earlier
    # keyframe holds, that keyframe is taken again and the chain's pose is solved against it
    intr, frames, truth = look_around
    off, (t_off, r_off) = _stand(intr, frames, truth, OdometryConfig(self_calibrate=False, revisit_keyframes=False))
    on, (t_on, r_on) = _stand(intr, frames, truth, OdometryConfig(self_calibrate=False, revisit_keyframes=True))
    assert off.revisits == 0 and on.revisits >= 2
    assert on.keyframes < off.keyframes
    assert r_on < r_off and r_on < 0.08  # deg, back where it started
    assert t_on < 0.01


def test_a_keyframe_is_not_taken_again_where_its_pose_is_far_off_the_chains(look_around):
    # a keyframe whose pose in the chain is 2 deg off what its points say now (a match gone
    # wrong, a body that stood there) is past what a stand drifts: new keyframes are made instead
    intr, frames, truth = look_around

    def spoil(fo):
        for kf in fo.stored:
            kf.T_w_kf = kf.T_w_kf @ se3.make(se3.exp_so3([0.0, math.radians(2.0), 0.0]), np.zeros(3))

    # (the first keyframe is taken again at frame 41, when half its tracks are lost, and sought
    # again at frame 83, when the view swings back to it)
    fo, _ = _stand(intr, frames[:90], truth[:90], OdometryConfig(self_calibrate=False, revisit_keyframes=True),
                   spoil=(60, spoil))
    assert fo.revisit_tries == 2 and fo.revisits == 1
    assert fo.keyframes == 2


def test_the_chain_of_keyframes_starts_again_where_a_step_fails(look_around):
    intr, frames, truth = look_around
    fo = FlowOdometry(intr, OdometryConfig(self_calibrate=False, revisit_keyframes=True))
    for i in range(10):
        c, d = frames[i]
        assert fo.step(c, d, i * FRAME_NS).ok
    assert len(fo.stored) == 1
    c, d = frames[10]
    r = fo.step(np.zeros_like(c), d, 10 * FRAME_NS)  # a blank frame (the lens covered): no pose
    assert not r.ok
    assert len(fo.stored) <= 1 and all(kf.stamp_ns == 10 * FRAME_NS for kf in fo.stored)
    assert np.allclose(fo.T_w_prev, np.eye(4))
