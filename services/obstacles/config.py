"""Configuration of the obstacles service: section ``[obstacles]`` (env ``WAYGUIDE_OBSTACLES_*``)."""

from __future__ import annotations

from dataclasses import dataclass

from wayguide.errors import ConfigError


@dataclass
class ObstaclesConfig:
    # --- the user -------------------------------------------------------------------------
    #: Whose calibration to load/store (one JSON file per user under ``calibration_dir``).
    user: str = "default"
    #: Height of the user (top of the head); overhangs up to this plus ``head_margin_m`` count.
    user_height_m: float = 1.75
    #: Camera height above the floor when standing. 0 = take it from the per-user calibration,
    #: else (no calibration yet) ``user_height_m - camera_below_head_top_m``.
    camera_height_m: float = 0.0
    #: A head-worn D455 sits about this far below the top of the head (forehead mount).
    camera_below_head_top_m: float = 0.12
    #: Where per-user calibrations are stored ("" = ~/.local/share/wayguide/obstacles).
    calibration_dir: str = ""
    #: Refresh the stored height from robust floor-plane fits while the floor is clearly visible.
    refresh_calibration: bool = True

    # --- where to look ----------------------------------------------------------------------
    #: Width of the walking corridor: the "ahead" sector is |lateral| < corridor_width_m / 2.
    corridor_width_m: float = 0.9
    #: The "left" / "right" sectors extend this far beyond the corridor on each side.
    side_width_m: float = 1.0
    #: Depth beyond this is ignored (the D455 error grows with z^2; 5 m is ~4 cm rms).
    max_range_m: float = 5.0
    #: Depth closer than this is not trusted (the D455 sees nothing under ~0.4 m).
    min_range_m: float = 0.4
    #: Hazards are reported only up to this horizontal distance.
    max_hazard_distance_m: float = 4.5
    #: The classification runs on cells of grid_step_px x grid_step_px pixels (speed; noise).
    grid_step_px: int = 4

    # --- floor tolerance (height above the fitted floor), growing with distance d -------------
    #: tol(d) = floor_tol_base_m + floor_tol_per_m * d + floor_tol_per_m2 * d^2.
    floor_tol_base_m: float = 0.035
    floor_tol_per_m: float = 0.008
    floor_tol_per_m2: float = 0.003
    #: Cells of one class needed in a sector before it counts as a hazard (noise rejection).
    min_hazard_cells: int = 4

    # --- classes ------------------------------------------------------------------------------
    #: Things whose lowest part is at least this high leave free space under them that a cane
    #: sweeps through: overhang (branches, signs, open truck doors).
    overhang_min_height_m: float = 0.7
    #: Margin above the head for overhangs; anything higher is out of the way (ceiling, canopy).
    head_margin_m: float = 0.15
    #: An obstacle at least this wide (lateral) and this tall, facing the user, is a wall.
    wall_min_width_m: float = 1.2
    wall_min_height_m: float = 1.4
    #: "unknown" ahead when more than this share of the corridor cells within 3 m has no depth.
    unknown_max_invalid_share: float = 0.6

    # --- attitude and floor fit -------------------------------------------------------------
    #: IMU older than this (against the depth frame's stamp) is stale.
    imu_stale_s: float = 0.3
    #: Complementary filter time constant: gyro for fast head motion, gravity over this time.
    #: Walking (sim gait, 3 scenarios): 0.5 s leaves p99 errors of 5-7 deg (gait acceleration
    #: leaks in), 2-3 s about 2.5 deg (gyro bias 0.3 deg/s times tau stays small).
    attitude_time_constant_s: float = 2.5
    #: The depth floor fit may correct the IMU attitude by at most this much ...
    max_attitude_correction_deg: float = 8.0
    #: ... and the calibrated camera height by at most this much: head bob is 3-5 cm peak to
    #: peak, the calibration good to ~2 cm. A floor farther off than this is not the floor the
    #: user stands on (the road seen from a 10-17 cm kerb: the fit lands 7-12 cm off) or the
    #: calibration is stale (the online calibration says so and replaces it).
    max_height_correction_m: float = 0.07

    # --- tracking and speech ------------------------------------------------------------------
    #: A hazard is raised when seen in track_on_frames of the last track_window frames ...
    track_on_frames: int = 2
    track_window: int = 3
    #: ... and dropped after track_off_frames frames in a row without it.
    track_off_frames: int = 3
    #: Obstacles / drop-offs ahead closer than this are "urgent" ("Stop.").
    urgent_distance_m: float = 1.5
    #: Hazards farther than this are not spoken (still published).
    speak_distance_m: float = 3.0
    #: Repeat a standing warning after this long (voice dedups by key and magnitude).
    speech_repeat_s: float = 3.0
    #: Time to live of a speech request: a stale warning is worse than none.
    speech_ttl_s: float = 1.5

    # --- outputs ------------------------------------------------------------------------------
    publish_labels: bool = False

    def validate(self) -> None:
        positive = ("user_height_m", "corridor_width_m", "max_range_m", "floor_tol_base_m", "imu_stale_s",
                    "speech_ttl_s", "attitude_time_constant_s")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"config [obstacles].{name}: expected > 0, got {getattr(self, name)}")
        if self.camera_height_m < 0 or self.camera_height_m > 2.5:
            raise ConfigError(f"config [obstacles].camera_height_m: expected 0 (calibrate) or 0..2.5 m, "
                              f"got {self.camera_height_m}")
        if self.grid_step_px < 1 or self.grid_step_px > 16:
            raise ConfigError(f"config [obstacles].grid_step_px: expected 1..16, got {self.grid_step_px}")
        if not 1 <= self.track_on_frames <= self.track_window:
            raise ConfigError(f"config [obstacles].track_on_frames: expected 1..track_window "
                              f"({self.track_window}), got {self.track_on_frames}")
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(f"config [obstacles].min_range_m: expected < max_range_m ({self.max_range_m}), "
                              f"got {self.min_range_m}")

    def default_camera_height_m(self) -> float:
        """Camera height before any calibration."""
        if self.camera_height_m > 0:
            return self.camera_height_m
        return self.user_height_m - self.camera_below_head_top_m
