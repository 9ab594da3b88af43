"""Configuration of the crossroad service, section ``[crossroad]`` (env ``WAYGUIDE_CROSSROAD_*``)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from services.crossroad.crossing import CrossingConfig
from services.crossroad.decision import DecisionConfig
from services.crossroad.ranging import Intrinsics, RangingConfig
from services.crossroad.road import RoadConfig
from wayguide.errors import ConfigError


@dataclass
class CrossroadConfig:
    # -- detector ------------------------------------------------------------------------------
    detector: str = "yolo"            # yolo | sim (sim: detector model on sim/truth boxes)
    model_path: str = ""              # empty: the YOLOX-Nano shipped in services/crossroad/models
    profile_path: str = ""            # empty: models/detector_profile.json
    threads: int = 1                  # onnxruntime intra-op threads
    score_threshold: float = 0.3
    tiling: bool = False              # native-resolution tiles on the side camera (range x2, cost x5+)
    front_tiling: bool = False
    #: Tile only this band of the side image (fractions of its height; 0-1 = whole frame): on a
    #: side camera looking along the road the far vehicles are near the horizon.
    tile_band_top: float = 0.0
    tile_band_bottom: float = 1.0
    sim_seed: int = 0                 # --detector sim: seed of the detector model's randomness
    # -- tracking / ranging ----------------------------------------------------------------------
    tracker: str = "bytetrack"        # bytetrack | nearest_x (the paper)
    track_max_age_s: float = 1.0
    ranging: str = "pinhole"          # pinhole | paper_area
    window_s: float = 3.0
    depth_max_m: float = 8.0
    #: Height of the smallest car the reliable range must cover (m): a small car, not the mean.
    reliable_car_height_m: float = 1.4
    # -- road ---------------------------------------------------------------------------------
    road_memory_s: float = 30.0
    side_on_aspect: float = 1.4
    # -- decision -----------------------------------------------------------------------------
    road_width_m: float = 7.0
    lanes: int = 2
    kerb_offset_m: float = 0.5
    walking_speed_mps: float = 0.9
    reaction_margin_s: float = 2.0
    safety_margin_m: float = 2.0
    speed_limit_kmh: float = 50.0
    #: The road is one-way (from the user or a map); otherwise the service never says CROSS.
    road_one_way: bool = False
    speeding_factor: float = 1.2
    stale_s: float = 0.3
    min_watch_s: float = 2.0
    min_clear_s: float = 1.0
    trust_green_light: bool = False
    # -- crossing -----------------------------------------------------------------------------
    veer_heading_deg: float = 15.0
    veer_lateral_m: float = 0.75
    arrived_hold_s: float = 3.0
    # -- cameras when no CameraInfo has arrived (the sim's webcam: 640x480, ~60 deg) -------------
    side_width: int = 640
    side_height: int = 480
    side_hfov_deg: float = 60.0
    front_width: int = 640
    front_height: int = 480
    front_hfov_deg: float = 79.3
    # -- node -----------------------------------------------------------------------------------
    decision_period_s: float = 0.1
    speak: bool = True

    def validate(self) -> None:
        if self.detector not in ("yolo", "sim"):
            raise ConfigError(f"[crossroad].detector: expected 'yolo' or 'sim', got {self.detector!r}")
        if self.tracker not in ("bytetrack", "nearest_x"):
            raise ConfigError(f"[crossroad].tracker: expected 'bytetrack' or 'nearest_x', got {self.tracker!r}")
        if self.ranging not in ("pinhole", "paper_area"):
            raise ConfigError(f"[crossroad].ranging: expected 'pinhole' or 'paper_area', got {self.ranging!r}")
        for name in ("road_width_m", "walking_speed_mps", "speed_limit_kmh", "stale_s", "window_s"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"[crossroad].{name}: expected > 0, got {getattr(self, name)}")
        if self.lanes < 1:
            raise ConfigError(f"[crossroad].lanes: expected >= 1, got {self.lanes}")
        if not 0.0 <= self.tile_band_top < self.tile_band_bottom <= 1.0:
            raise ConfigError(f"[crossroad].tile_band_top/bottom: expected 0 <= top < bottom <= 1, "
                              f"got {self.tile_band_top}, {self.tile_band_bottom}")
        if self.threads < 1:
            raise ConfigError(f"[crossroad].threads: expected >= 1, got {self.threads}")

    def tile_band(self) -> tuple[float, float] | None:
        if self.tile_band_top <= 0.0 and self.tile_band_bottom >= 1.0:
            return None
        return (self.tile_band_top, self.tile_band_bottom)

    def decision(self) -> DecisionConfig:
        """The decision's settings are the fields of this section with the same names."""
        return DecisionConfig(**{f.name: getattr(self, f.name) for f in fields(DecisionConfig) if hasattr(self, f.name)})

    def ranging_config(self) -> RangingConfig:
        return RangingConfig(mode=self.ranging, margin_m=self.safety_margin_m, window_s=self.window_s,
                             depth_max_m=self.depth_max_m)

    def road(self) -> RoadConfig:
        return RoadConfig(side_on_aspect=self.side_on_aspect, memory_s=self.road_memory_s)

    def crossing(self) -> CrossingConfig:
        return CrossingConfig(veer_heading_deg=self.veer_heading_deg, veer_lateral_m=self.veer_lateral_m)

    def default_intrinsics(self, camera: str) -> Intrinsics:
        if camera == "front":
            return Intrinsics.from_fov(self.front_width, self.front_height, self.front_hfov_deg)
        return Intrinsics.from_fov(self.side_width, self.side_height, self.side_hfov_deg)
