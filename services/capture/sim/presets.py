"""Named simulated recordings shared by the demo, the integration and the compose replay tests.

A preset is a scenario, seed, duration, simulator parameters and which side webcams are rendered,
plus the ``[crossroad]`` settings a user would give for that road (its width, lanes, speed limit,
one-way, the side camera's lens band). Rendering one costs minutes on 2 cores, so it is made once
per simulator version: :func:`cached_recording` names the file by a hash of the simulator's
sources and the preset, and writes it atomically (a reader never sees a half-written file).

``tele-crossing`` (the demo's and the replay tests' walk): a 2-lane one-way 20 km/h road with
traffic from the right, seen by a 1920x1080 30 deg tele lens on the right webcam (rendered at a
quarter of its resolution: ``--detector sim`` takes the true boxes through the measured detector
model, so its pixels are not read). A car in the far lane crosses the front view at ~3.5 s (the
road is seen, the right camera is enabled), a car in the near lane reaches the crossing line at
9 s, then the road is empty. The walker reaches the kerb (3 m ahead) at ~4.5 s, waits, steps off
at ~14.5 s (after the gap opened: a recording cannot react to CROSS), veers 20 deg to the left
after 1.5 m and reaches the far kerb at ~24.5 s. 10 frames/s: enough for crossroad and obstacles,
a third of the render cost and file size (odometry is measured at 30 Hz in bench/odometry.py).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wayguide.errors import ConfigError

SIM_DIR = Path(__file__).resolve().parent

#: The tele crossing's road (shared by its simulator parameters and crossroad's settings).
TELE_ROAD_WIDTH_M = 7.0
TELE_LANES = 2
TELE_SPEED_KMH = 20.0


@dataclass(frozen=True)
class Preset:
    name: str
    scenario: str
    seed: int
    duration_s: float
    side_cameras: str  # "", "right", "left", "left,right"
    params: dict[str, Any] = field(default_factory=dict)
    #: ``[crossroad]`` settings for this road, as a user would put them in the config file.
    crossroad: dict[str, Any] = field(default_factory=dict)

    def digest(self) -> str:
        h = hashlib.sha256()
        for p in sorted(SIM_DIR.glob("*.py")):
            h.update(p.read_bytes())
        h.update(json.dumps([self.scenario, self.seed, self.duration_s, self.side_cameras, self.params],
                            sort_keys=True).encode())
        return h.hexdigest()[:12]

    def file_name(self) -> str:
        return f"{self.name}-{self.scenario}-s{self.seed}-{self.duration_s:g}s-{self.digest()}.mcap"

    def crossroad_toml(self) -> str:
        """The ``[crossroad]`` table of a wayguide config file for this road."""
        lines = ["[crossroad]"]
        for k, v in self.crossroad.items():
            lines.append(f"{k} = {json.dumps(v)}")  # TOML and JSON agree on bools, numbers, strings
        return "\n".join(lines) + "\n"


PRESETS: dict[str, Preset] = {
    "tele-crossing": Preset(
        name="tele-crossing", scenario="crossing", seed=1, duration_s=29.0, side_cameras="right",
        params={
            "fps": 10.0, "lanes": TELE_LANES, "lane_width_m": TELE_ROAD_WIDTH_M / TELE_LANES, "one_way": True,
            "direction": "from_right", "kerb_distance_m": 3.0, "wait_s": 13.0, "veer_deg": 20.0,
            "speed_kmh": TELE_SPEED_KMH, "side_width": 1920, "side_height": 1080, "side_hfov_deg": 30.0,
            "side_render_scale": 0.25,
            "vehicles": [{"class": "car", "lane": 1, "arrive_s": 3.5, "speed_kmh": TELE_SPEED_KMH},
                         {"class": "car", "lane": 0, "arrive_s": 9.0, "speed_kmh": TELE_SPEED_KMH}],
        },
        crossroad={
            "detector": "sim", "tiling": True, "road_width_m": TELE_ROAD_WIDTH_M, "lanes": TELE_LANES,
            "speed_limit_kmh": TELE_SPEED_KMH, "road_one_way": True,
            # the tele lens's far vehicles sit in the middle band of the image
            "tile_band_top": 0.35, "tile_band_bottom": 0.65,
        },
    ),
}


def time_to_zone_s(vehicle: dict, margin_m: float) -> float:
    """Seconds until a ``sim/truth`` vehicle is within ``margin_m`` of the crossing line (0 while
    it is, inf once it has passed): for tests that judge crossroad's decisions against the truth."""
    ahead, speed = float(vehicle["distance_along_road_m"]), float(vehicle["speed_mps"])
    length = float(vehicle["length_m"])
    if -(length + margin_m) <= ahead <= margin_m:
        return 0.0
    if ahead > margin_m and speed > 0:
        return (ahead - margin_m) / speed
    return math.inf


def preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"sim preset: expected one of {sorted(PRESETS)}, got {name!r}") from None


def default_cache_dir() -> Path:
    """Outside the work tree, so a fresh clone on a machine that rendered this simulator version
    before reuses it (``WAYGUIDE_CACHE_DIR`` moves it). A stale file is never used: names carry
    the hash of the simulator's sources."""
    return Path(os.environ.get("WAYGUIDE_CACHE_DIR") or Path.home() / ".cache" / "wayguide") / "recordings"


def cached_recording(p: Preset, cache_dir: Path | None = None, device: str = "wg0") -> Path:
    """The preset's recording, rendered into the cache if it is not there yet."""
    from services.capture.sim.cli import write_recording

    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / p.file_name()
    if path.exists():
        return path
    with tempfile.TemporaryDirectory(prefix=f"wg-{p.name}-") as tmp:
        made = Path(write_recording(p.scenario, p.seed, p.duration_s, tmp, side_cameras=p.side_cameras,
                                    device=device, compress=True, **p.params))
        part = path.with_suffix(f".tmp{os.getpid()}")
        shutil.copy(made, part)
        config = made.parent / (made.stem + ".config.json")
        if config.exists():
            shutil.copy(config, path.with_suffix(".config.json"))
        part.rename(path)
    for old in cache.glob(f"{p.name}-*.mcap"):  # recordings of older simulators
        if old != path:
            old.unlink(missing_ok=True)
    return path


if __name__ == "__main__":
    import argparse
    import time

    ap = argparse.ArgumentParser(description="render a preset recording into the cache (prints its path)")
    ap.add_argument("name", nargs="?", default="tele-crossing", choices=sorted(PRESETS))
    ap.add_argument("--cache-dir")
    a = ap.parse_args()
    t0 = time.monotonic()
    out = cached_recording(preset(a.name), Path(a.cache_dir) if a.cache_dir else None)
    print(f"{out} in {time.monotonic() - t0:.0f} s")
