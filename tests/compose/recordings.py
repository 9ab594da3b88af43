"""The simulated walk the compose replay tests play, made once per simulator version.

Rendering it takes a minute or two on 2 cores, and again whenever ``services/capture/sim`` changes
(the file is named by a hash of those sources and cached in :data:`CACHE_DIR`).
So the compose session starts it in a subprocess *before* the image build (:func:`start_render`,
from the ``image`` fixture) and the ``walk`` fixture waits for it (:func:`ensure_walk`): the image
build (I/O and network bound: debootstrap, wheels, layer export) and the render (CPU bound) overlap.

    python -m tests.compose.recordings      # render it by hand (prints the path)
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from services.capture.sim.presets import cached_recording, default_cache_dir, preset

REPO = Path(__file__).resolve().parents[2]
DEVICE = "wg0"
#: The walk: the simulator's tele-crossing preset (services/capture/sim/presets.py), the same the
#: demo and tests/integration/test_crossroad_sim_replay.py play: a kerb 3 m ahead, a wait while a
#: car comes on a one-way road, the crossing with a veer, the far kerb. 10 frames/s, frames
#: JPEG/PNG compressed as capture sends them across the link.
PRESET_NAME = "tele-crossing"
#: The cache (outside the work tree, keyed by the simulator's sources: a stale file is never used,
#: and the tests work the same with an empty cache: they render). WAYGUIDE_CACHE_DIR moves it.
CACHE_DIR = default_cache_dir()
#: The longest a render may take (measured ~1.5 min on 2 busy cores; generous for a slow CI).
RENDER_TIMEOUT_S = 1200


def walk_preset():
    return preset(PRESET_NAME)


def walk_path() -> Path:
    """Where the walk of the current simulator sources is (or will be) cached."""
    return CACHE_DIR / walk_preset().file_name()


def render_walk(path: Path) -> Path:
    """Render the walk into the cache (atomically: a reader never sees a half-written file)."""
    made = cached_recording(walk_preset(), path.parent, device=DEVICE)
    assert made == path, f"rendered {made}, expected {path}"
    return path


def start_render() -> subprocess.Popen | None:
    """Start rendering the walk in the background if it is not cached; None if it is."""
    if walk_path().exists():
        return None
    log = CACHE_DIR / "render.log"
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "tests.compose.recordings"], cwd=REPO,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)


def ensure_walk(render: subprocess.Popen | None = None) -> Path:
    """The cached walk: waits for a background render, or renders here if none is running."""
    path = walk_path()
    if render is not None:
        t0 = time.monotonic()
        try:
            rc = render.wait(RENDER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            render.kill()
            raise RuntimeError(f"rendering the walk took over {RENDER_TIMEOUT_S} s") from None
        print(f"walk render: waited {time.monotonic() - t0:.0f} s for the background render (rc {rc})")
        if rc != 0 or not path.exists():
            tail = (CACHE_DIR / "render.log").read_text(errors="replace")[-2000:]
            raise RuntimeError(f"the background render of the walk failed (rc {rc}):\n{tail}")
    if not path.exists():
        render_walk(path)
    return path


if __name__ == "__main__":
    t0 = time.monotonic()
    out = render_walk(walk_path())
    print(f"{out} in {time.monotonic() - t0:.0f} s")
