"""The simulated walk the compose replay tests play, made once per simulator version.

Rendering it takes minutes on 2 cores, and again whenever ``services/capture/sim`` changes (the
file is named by a hash of those sources and cached in :data:`CACHE_DIR`).
So the compose session starts it in a subprocess *before* the image build (:func:`start_render`,
from the ``image`` fixture) and the ``walk`` fixture waits for it (:func:`ensure_walk`): the image
build (I/O and network bound: debootstrap, wheels, layer export) and the render (CPU bound) overlap.

    python -m tests.compose.recordings      # render it by hand (prints the path)
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEVICE = "wg0"
SCENARIO, SEED, WALK_S = "crossing", 7, 24.0
#: One lane and a 4 s wait keep the walk short (kerb ~9 s, crossing ~13-19 s): the simulator
#: renders ~15 frames/s on these machines, so the recording is made once per simulator version.
#: Frames JPEG/PNG compressed, as capture sends them across the link.
SIM_PARAMS = {"lanes": 1, "wait_s": 4.0}
#: The cache: outside the work tree, so a fresh clone (CI) on a machine that rendered this simulator
#: version before reuses it. Keyed by the simulator's sources, so a stale file is never used; the
#: tests work the same with an empty cache (they render). WAYGUIDE_CACHE_DIR moves it.
CACHE_DIR = Path(os.environ.get("WAYGUIDE_CACHE_DIR") or Path.home() / ".cache" / "wayguide") / "recordings"
#: The longest a render may take (measured ~4-6 min on 2 busy cores; generous for a slow CI).
RENDER_TIMEOUT_S = 1200


def _sim_source_hash() -> str:
    h = hashlib.sha256()
    for p in sorted((REPO / "services" / "capture" / "sim").glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def walk_path() -> Path:
    """Where the walk of the current simulator sources is (or will be) cached."""
    params = "-".join(f"{k}{v}" for k, v in sorted(SIM_PARAMS.items()))
    return CACHE_DIR / f"{SCENARIO}-s{SEED}-{int(WALK_S)}s-{params}-{_sim_source_hash()}.mcap"


def render_walk(path: Path) -> Path:
    """Render the walk into ``path`` (atomically: a reader never sees a half-written file)."""
    from services.capture.sim.cli import write_recording

    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="wg-walk-") as tmp:
        made = Path(write_recording(SCENARIO, SEED, WALK_S, tmp, side_cameras=True, device=DEVICE,
                                    compress=True, **SIM_PARAMS))
        part = path.with_suffix(f".tmp{os.getpid()}")
        shutil.copy(made, part)
        part.rename(path)
    for old in path.parent.glob(f"{SCENARIO}-s{SEED}-*.mcap"):  # recordings of older simulators
        if old != path:
            old.unlink(missing_ok=True)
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
