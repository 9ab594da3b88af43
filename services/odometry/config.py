"""``[odometry]`` configuration (env ``WAYGUIDE_ODOMETRY_<FIELD>``)."""

from __future__ import annotations

from dataclasses import dataclass

from wayguide.errors import ConfigError

METHODS = ("auto", "xshape", "flow", "fit", "paper-flow")
#: A prefilter wider than this smooths away the corners flow needs (its window is 15 px).
MAX_PREFILTER_SIGMA_PX = 3.0


@dataclass
class OdometryConfig:
    method: str = "auto"

    # --- depth validity -------------------------------------------------------------------
    min_depth_m: float = 0.3  # D455 minimum range is ~0.4 m at 640x480; below is noise
    max_depth_m: float = 8.0  # depth error grows with z^2; beyond ~8 m it is too coarse for odometry

    # --- method 2: tracked features + flow + depth ---------------------------------------
    #: Corners per keyframe (goodFeaturesToTrack) and their spacing. Each keyframe's pose error,
    #: the step of the heading's random walk, is partly the noise of its points (keyframe depth,
    #: tracking), which averages down with their number: 250 corners 12 px apart (~160 with depth
    #: per keyframe) gave 0.10 / 0.075 deg per sqrt(m) on tuning street 102 / corridor 104; with
    #: the self-calibration, 1500 corners 6 px apart (~950 with depth) 0.054 on street 102, 1000
    #: corners 8 px apart 0.062 / 0.044 (3 runs each).
    #: 40 fresh walks: 36 -> 38 under 1 % drift, worst 2.73 -> 1.54 %, for 7 -> 16 ms per frame
    #: (services/odometry/README.md, "More corners").
    max_features: int = 1500
    min_feature_distance_px: int = 6
    feature_quality: float = 0.005
    lk_window_px: int = 15
    lk_levels: int = 3
    fb_max_px: float = 1.0  # forward-backward check: drops salt-and-pepper jumps
    min_points: int = 25  # rescan when fewer tracked points with depth remain
    min_inliers: int = 15
    ransac_reproj_px: float = 2.0
    keyframe_min_ratio: float = 0.5  # new keyframe when fewer than this share of the keyframe's points remain
    max_rotation_radps: float = 6.0  # paper: reset the tracks on a rotation faster than this (gyro)
    max_walk_speed_mps: float = 2.5  # faster apparent motion of the scene is a dynamic body
    orb_features: int = 2000  # descriptor matching when flow loses the track (large baselines)
    orb_ratio: float = 0.8
    paper_factor: float = 1.0  # the paper's calibration factor of its distance relation
    refine_depth: bool = True  # add the depth of matched points in the new frame to the PnP refinement
    #: Weight of each dense point-to-plane term (dense.py) against a tracked corner's in the
    #: refinement; 0 = corners only. ~4800 surface points at 0.1 weigh like ~480 corners.
    dense_weight: float = 0.1
    #: ... used only when fewer corners than this hold the pose (wide baselines, a turn, a blank
    #: view): with more, the corners alone do as well on the simulated walks (tuning seeds
    #: 100-104: drift 0.44-0.96 % either way) at half the cost (+13 ms per frame).
    dense_below_inliers: int = 80
    #: The refinement accounts for the noise of the keyframe depth of each point (flow.py,
    #: refine_with_depth's ref_sigma_m) instead of taking the keyframe's 3-D points as exact.
    ref_depth_noise: bool = True
    #: After an ORB fallback, re-track the previous frame's corners from the ORB pose and solve
    #: again from all of them (flow._guided_step).
    guided_retrack: bool = True
    #: A track that lives on past its keyframe keeps its 3-D point (moved by the pose, fused
    #: with the new keyframe's depth, started again when it no longer fits) instead of taking a
    #: new one from the new depth (flow.py, _new_keyframe). Off: tuning walks 0.75 -> 0.48 % mean
    #: drift, but no change on 40 fresh walks (better on 19, worse on 21; services/odometry/README.md).
    #: Needs self_calibrate = false (a carried point keeps its old ray).
    carry_points: bool = False
    #: Each track's chained flow is refined against the keyframe's image (flow.py, _track). It
    #: removes a slow walk's bias in the unit scene (test_odometry_tracks.py) and the chained
    #: flow's drift while the walker stands and looks around: on fresh stops walks the heading
    #: error gained per stand fell ~5x (e.g. 113 -> 24 mdeg RMS; services/odometry/README.md,
    #: "The stands' heading error is the chained flow's drift", 2026-12-23). Ungated, at walking
    #: speed it costs (4 fresh walks +0.12 % drift, 3 worse; the stops walks' walking segments
    #: worse on each; tuning mean 0.75 -> 0.80 % when it was built), for +2 ms per frame. Three gates
    #: below (2026-12-23), each tested alone first: each kept the stands' gain (12 of 12 stops walks lower)
    #: and changed 8 fresh walks at walking speed by +0.02 +- 0.05 %, within their spread, which
    #: failed the test set down before their runs ("no worse"; README, "The gates built as options").
    #: On since 2026-12-23 with the speed and scale gates together (below), after a test set down
    #: before its runs: stops 43 / 44 stands 94 -> 29 / 113 -> 28 mdeg RMS; 24 fresh walks at
    #: walking speed (corridor and turns 33-38, street and crowd 61-66) -0.016 +- 0.034 % mean
    #: final drift, 14 better, one over 1 % either way (street 63 1.35 -> 1.05 %).
    keyframe_tracking: bool = True
    #: keyframe_tracking refines a track against its keyframe only while the previous frame is
    #: within this distance (m) of where the keyframe was made; 0: everywhere (the option as
    #: first measured). An LK patch matched across a change of scale errs: at 0.10 m from a
    #: keyframe whose points lie 2-5 m away the patch has grown 2-5 %, ~0.15-0.4 px at the edge
    #: of the 15 px window (lk_window_px), as large as the chained flow's own error over a keyframe's ~11
    #: frames at walking speed; a walker standing and looking round stays within a few cm.
    #: 0.10 was set before the first run (2026-12-23) and not tuned since. Off: stops 33 / 34
    #: stands 125 -> 41 / 157 -> 34 mdeg, but 8 fresh walks +0.020 +- 0.045 % (corridors worse).
    keyframe_tracking_within_m: float = 0.0
    #: keyframe_tracking refines only the tracks whose keyframe patch the previous frame sees at
    #: nearly the keyframe's scale: the point's range (its distance from the camera; a turn of
    #: the head changes its depth off the image's centre, not its size) from the keyframe over
    #: its range now off from 1 by less than this share; 0: every track. A patch grown by s moves its edge by
    #: s * lk_window_px / 2 (7.5 px for the 15 px window), and flow solved for a shift alone
    #: errs by a part of that where the texture is uneven; at 1 % that is 0.075 px, the chained
    #: flow's own error over a few frames. Standing, every point keeps its scale; walking, a
    #: wall passing 1 m to the side leaves it within a frame, a far facade after ~0.1 m.
    #: 0.01 was set from this before any run (2026-12-23), after the distance gate above (0.10 m)
    #: cost the corridors on 3 of 3 walks (their near wall's patches change scale within 0.10 m).
    #: Alone: stops 35-38 stands lower 4 of 4 (e.g. 280 -> 49 mdeg), 8 fresh walks +0.015 +- 0.056 %.
    #: On since 2026-12-23 with the speed gate (keyframe_tracking's comment has the test).
    keyframe_tracking_max_scale: float = 0.01
    #: keyframe_tracking refines only while the camera has moved slower than this (m/s, its
    #: distance from the keyframe over the time since it was made); 0: at any speed. A walker
    #: standing and looking round sways a few cm/s; the slowest walking is ~0.5 m/s (1.1 in the
    #: simulator). Set to 0.3 between them (2026-12-23, before any run) after both gates above
    #: cost the corridors at walking speed: the refinement is what a stand needs, not a walk.
    #: Alone: stops 39-42 stands lower 4 of 4 (e.g. 127 -> 24 mdeg), final drift -0.11 +- 0.15 %;
    #: 8 fresh walks +0.022 +- 0.057 % (it acts there only at the start and the kerbs). Alone on
    #: 23 more fresh walks: mean +0.002 +- 0.028 %, but corridor 30 0.96 -> 1.19 %, so not alone:
    #: on since 2026-12-23 with the scale gate (keyframe_tracking's comment has the test).
    keyframe_tracking_max_speed_mps: float = 0.3
    #: A flow step that turns far off the gyro (flow.py, GYRO_GATE_DEG) is a lock on a moving
    #: body: the second consensus of the tracks is taken if it turns with the gyro, else none,
    #: and the whole-frame fit is not trusted for a while (fusion.py, MOVING_BODY_HOLD_S). On since
    #: 2026-12-14: slow corridor 101 (a person overtaking) 17.4 -> 0.50 % drift; 15 fresh slow
    #: walks 13 under 1 % as without it; 40 fresh walks at walking speed 36 under 1 % as without it
    #: (median 0.52 against 0.55 %, mean difference -0.004 %: no change beyond the spread;
    #: services/odometry/README.md). Off takes the chain's own rotation whatever the gyro says.
    gyro_gate: bool = True
    #: When the gyro gate refuses RANSAC's consensus, a consensus of the points it left out is
    #: the world only if its step also continues the last one (flow.STEP_CONTINUITY_MPS); else
    #: the consensus is sought again with the rotation taken from the gyro (flow.translation_ransac:
    #: the world, the consensus that continues the last step, against a body's own motion), and
    #: the refined step must then turn with the gyro too. People coming towards the walker turn
    #: with the gyro as the world does, and in crowd 3 the second consensus was theirs: the
    #: keyframe locked on them (services/odometry/README.md, "Keyframes locked on people"). On
    #: since 2026-12-15. It acts only where the gate refuses a consensus; on the 58 fresh walks
    #: run with it (corridors and turns 10-19, streets and crowds 30-39, slow 10-14, stops 10-12)
    #: 10 changed: 7 for the better (stops 10 2.90 -> 2.14 %, crowd 32 1.44 -> 0.52 %, slow crowd
    #: 14's distance error 0.82 -> 0.05 %), 3 a little worse (at most +0.18 %); 48 were the same
    #: bit for bit. Off: a second consensus that turns with the gyro is taken whatever its step.
    gyro_rotation_consensus: bool = True
    #: A new keyframe takes no corners, for 1 s, in the image cells where most of the last
    #: keyframe's tracks were refused with offsets that go one way, in the image and in depth
    #: (flow.REFUSED_CELL_*): a person the walker follows is refused as soon as their points break
    #: off the world's motion, but each new keyframe took their corners again and its first steps
    #: were pulled by them. On since 2026-12-22: stops 10 2.14 -> 0.82 % drift (distance error
    #: 0.56 -> 0.06 %); 31 fresh walks no change beyond the spread (services/odometry/README.md,
    #: "New keyframes that skip where tracks were refused"). It marks some static surfaces too.
    skip_refused_cells: bool = True
    #: A keyframe made by a flow step anchors again only the tracks that step kept (its
    #: inliers), not those it refused in the same step (off: all it followed, the refused
    #: included, so a body's tracks refused in the step that ends a keyframe were re-anchored
    #: whatever skip_refused_cells' cells said). No effect with carry_points (it carries inliers).
    #: Off: measured 2026-12-22 on 8 fresh walks, drift -0.05 +- 0.07 % (5 better), stops 10
    #: 0.82 -> 0.99 % (services/odometry/README.md, "Two refinements of the cells, measured").
    keyframe_keeps_inliers: bool = False
    #: skip_refused_cells marks a cell only where the refused tracks' offsets from the pose
    #: average at least this many times ransac_reproj_px (0: no such test). A body's own motion
    #: puts them well past RANSAC's threshold; a static surface's tracks refused for their
    #: tracking error lie just past it (stops 10, corridor 44: median 3.4-3.5 px on people,
    #: 2.1-2.2 px elsewhere, with the 2 px threshold). Off: a person followed at the walker's
    #: speed diverges from the pose slowly and is refused just past the threshold, so at 1.25
    #: or 1.5 the followed-board unit test's keyframes take 9-12 % of their corners on it, as
    #: without skip_refused_cells; with keyframe_keeps_inliers, 8 fresh walks -0.10 +- 0.06 %
    #: (6 better) but stops 10 0.82 -> 1.19 % (README, "Two refinements of the cells, measured").
    refused_cell_min_offset_ratio: float = 0.0
    #: While the walker stands and looks around, a new keyframe is not made where a keyframe of
    #: the same chain (the one being left included) sees the view again (flow.py, _revisit): its
    #: points are found again from the pose the chain predicts, the pose is solved against them,
    #: and tracking goes on from that keyframe. Each new keyframe adds its own pose error to the
    #: heading (its random walk's step); a stand's keyframes taken again add none (on stops 0 and
    #: 15, 0.42 of 0.72 m and 0.75 of 0.86 m of the final error was gained standing;
    #: bench/odometry_stands.py). Off: measured 2026-12-22, the walks of that analysis gained
    #: (report walk stops 0 1.37 -> 0.53 % drift, stops 15 1.65 -> 0.40 %) but 6 fresh stops
    #: walks did not (19-24: +0.23, -0.77, +0.01, +0.15, +0.60, -0.07 %); 10 stops walks -0.17
    #: +- 0.19 % (5 better). At walking speed it never acts (services/odometry/README.md, "A
    #: stand's keyframes taken again"). On 8 more fresh stops walks (25-32, 2026-12-23) the
    #: stands' error fell on 6 of 8 (-17 +- 7 mdeg; the test set down before the runs asked 7):
    #: a stand's error is mostly the chained flow's drift inside a keyframe (keyframe_tracking).
    revisit_keyframes: bool = False
    #: The colour camera's intrinsics estimated online from the keyframe pairs (selfcal.py):
    #: the reported calibration is the prior, the estimate moves at most 2 % from it. On since
    #: 2026-12-14, with the 1500 corners: once their number averages the points' own noise, the
    #: intrinsics' error (the same for every point) is what is left of the heading's random walk.
    #: 40 fresh walks with 1500 corners: 38 under 1 % with it, 32 without (README). Alone, with
    #: 250 corners, it was no better (32 of 40 against 36). Cannot be combined with carry_points.
    self_calibrate: bool = True
    #: Each flow step as the difference of two poses solved from the same points: the previous
    #: frame's pose solved again from this frame's inliers (flow._pnp_step), so a point leaving
    #: the set does not move the chain. Off: 21 fresh walks 18 under 1 % drift against 17, mean
    #: difference -0.01 +- 0.08 % (no change beyond the spread) for +2 ms per frame (README).
    same_set_steps: bool = False
    #: Sigma (px) of a Gaussian that smooths the image flow tracks (flow.prefilter; 0 = off).
    #: Optical flow on an under-sampled (aliased) image is biased toward whole-pixel motion
    #: ("peak locking", known from particle image velocimetry): the simulator's images are point
    #: samples of nearest-texel textures, a sharpened camera image is close to that. Sigma 1 px
    #: takes the image's content at the Nyquist frequency (0.5 cycles/px) down to 1.4 % (the
    #: 7-tap kernel; exp(-2 pi^2 sigma^2 0.25) = 0.7 % for the continuous Gaussian) and keeps 98 %
    #: of a 32-px period: an anti-aliasing criterion, not a value fitted to the walks. Off: at 1 px
    #: it cut the tracks' lag behind the true expansion 3x (street seed 2, simulator exact:
    #: -0.050 -> -0.017 px per track), but the drift of 16 tuning walks did not change (mean
    #: 0.63 -> 0.61 %, better on 10, worse on 6, +-0.14 % standard error; services/odometry/README.md).
    track_prefilter_sigma_px: float = 0.0
    #: Each track's keyframe depth fused with the depth measured at it in every later frame of
    #: the keyframe (flow._fuse_depth; along its keyframe ray, gated, floored at half one
    #: measurement's noise). A PnP against noisy 3-D points is biased at second order: taken apart
    #: against the truth (bench/odometry_errors.py) the keyframe depth's part of the summed yaw
    #: error fell 3x (street 103 -1.54 -> -0.55 deg, street 19 -0.55 -> -0.16), and six tuning
    #: streets' mean drift 0.70 -> 0.52 %; but on 20 fresh streets and crowds it made no difference
    #: beyond the spread (17 of 20 under 1 % against 19, mean +0.03 +- 0.09 %; street 22 0.48 ->
    #: 1.94 %; services/odometry/README.md, "Track depth fused"), so it is an option, off.
    fuse_track_depth: bool = False
    #: The refinement estimates each keyframe point's depth with the pose (flow.refine_with_depth,
    #: joint_depth: a two-view bundle adjustment with the measured depth as prior) instead of
    #: marginalising it at its measured value; needs ref_depth_noise. With the noise model below
    #: at its measured values (0.5 px, 1.7) it takes the keyframe depth's part out of the chained
    #: poses' summed yaw error (bench/odometry_errors.py: street 103 -1.18 -> -0.22 deg, crowd 3
    #: -1.01 -> -0.67, what is left there being tracks on people), but on 20 fresh streets and
    #: crowds the drift did not change (16 of 20 under 1 % either way, mean +0.02 +- 0.09 %) and
    #: the distance error grew (mean 0.15 -> 0.21 %, +0.063 +- 0.009), so it is an option, off
    #: (services/odometry/README.md, "The keyframe depth estimated with the pose").
    joint_keyframe_depth: bool = False
    #: The refinement's noise model: a track's pixel noise (the tracks' rms error against the
    #: simulator's truth is 0.2 px one frame old and 0.5 px at 10 frames, a keyframe's end), and
    #: the depth noise as this multiple of flow.depth_sigma_m, the D455's z^2 law at a surface
    #: facing the camera (the simulator's depth at the tracks errs 1.73x that, rms; 1.6-1.7x
    #: robustly: the noise grows at grazing incidence on facades and the ground). The defaults are
    #: the model the marginalised refinement was tuned with.
    track_sigma_px: float = 1.0
    depth_noise_scale: float = 1.0

    # --- method 1: X-shape ----------------------------------------------------------------
    xshape_points: int = 41  # samples per diagonal of the X
    xshape_half_width_frac: float = 0.35  # half-size of the X as a fraction of the image width
    xshape_max_range_m: float = 5.0
    xshape_flatness_m: float = 0.04  # critical deviation from the plane (plus 1% of the depth)
    xshape_min_valid: float = 0.7

    # --- method 3: whole-frame fitting ----------------------------------------------------
    fit_width_px: int = 160  # the fit runs on images this wide (coarse-to-fine below it)
    fit_levels: int = 2
    fit_iterations: int = 8
    fit_residual_gray: float = 25.0  # pixels still off by more than this after the fit are dynamic
    fit_min_confidence: float = 0.3

    # --- automatic choice / fusion --------------------------------------------------------
    flow_min_confidence: float = 0.35
    gravity_window_s: float = 2.0  # averaging window of specific force and visual acceleration
    gravity_correct_s: float = 1.0  # time constant of levelling the world (0: off)
    still_window_s: float = 0.5
    # gyro check of flow rotations with an online bias (gyrofusion.py): off, measured no better
    # (corridor seed 1: 0.93 % drift against 0.74 % without; street seed 102: no change)
    gyro_fusion: bool = False
    #: Hold the heading to the walls in view (walls.py), auto only. Off: with parallel walls
    #: (the simulator's) it takes 40 of 40 walks under 1 % drift, but facades of buildings set at
    #: a few degrees to one another drag the heading (up to 6 % drift; services/odometry/README.md).
    wall_heading: bool = False
    distance_anchor_m: float = 0.25  # walked distance grows in chords of this length (no noise while still)
    mask_every_n: int = 3  # node: publish the dynamic mask every n frames

    def validate(self) -> None:
        if self.keyframe_tracking_max_speed_mps < 0:
            raise ConfigError(f"config [odometry].keyframe_tracking_max_speed_mps: expected >= 0 (0: any speed), got "
                              f"{self.keyframe_tracking_max_speed_mps}")
        if not 0 <= self.keyframe_tracking_max_scale < 1:
            raise ConfigError(f"config [odometry].keyframe_tracking_max_scale: expected 0 <= share < 1 (0: every "
                              f"track), got {self.keyframe_tracking_max_scale}")
        if self.keyframe_tracking_within_m < 0:
            raise ConfigError(f"config [odometry].keyframe_tracking_within_m: expected >= 0 (0: everywhere), got "
                              f"{self.keyframe_tracking_within_m}")
        if self.refused_cell_min_offset_ratio < 0:
            raise ConfigError(f"config [odometry].refused_cell_min_offset_ratio: expected >= 0, got "
                              f"{self.refused_cell_min_offset_ratio}")
        if self.dense_weight < 0:
            raise ConfigError(f"config [odometry].dense_weight: expected >= 0, got {self.dense_weight}")
        if self.method not in METHODS:
            raise ConfigError(f"config [odometry].method: expected one of {list(METHODS)}, got {self.method!r}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ConfigError(f"config [odometry]: expected 0 < min_depth_m < max_depth_m, got "
                              f"{self.min_depth_m}, {self.max_depth_m}")
        if self.min_inliers < 4 or self.min_points < self.min_inliers:
            raise ConfigError(f"config [odometry]: expected 4 <= min_inliers <= min_points, got "
                              f"{self.min_inliers}, {self.min_points}")
        if not 0 <= self.track_prefilter_sigma_px <= MAX_PREFILTER_SIGMA_PX:
            raise ConfigError(f"config [odometry].track_prefilter_sigma_px: expected 0 <= sigma <= "
                              f"{MAX_PREFILTER_SIGMA_PX}, got {self.track_prefilter_sigma_px}")
        if not (self.track_sigma_px > 0 and self.depth_noise_scale > 0):
            raise ConfigError(f"config [odometry]: expected track_sigma_px > 0 and depth_noise_scale > 0, got "
                              f"{self.track_sigma_px}, {self.depth_noise_scale}")
        if self.joint_keyframe_depth and not self.ref_depth_noise:
            raise ConfigError("config [odometry]: joint_keyframe_depth needs ref_depth_noise (expected it true)")
        if self.fit_width_px < 40:
            raise ConfigError(f"config [odometry].fit_width_px: expected >= 40, got {self.fit_width_px}")
        if self.self_calibrate and self.carry_points:
            # a carried point keeps its old ray, not backproject(kf_uv, z, k): the pair model breaks
            raise ConfigError("config [odometry]: self_calibrate and carry_points cannot be combined "
                              "(expected at most one of them true)")
