"""Draw the floor and the hazards over the colour frame, and write it as PNG.

Colours (BGR tints): floor green, obstacle red, drop-off magenta, overhang orange, wall yellow,
unknown (no depth) dark blue; a text box lists the reported hazards and the status.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.obstacles import classify as cl

TINT_BGR = {
    cl.FLOOR: (60, 200, 60),
    cl.OBSTACLE: (40, 40, 230),
    cl.DROP_OFF: (220, 40, 220),
    cl.OVERHANG: (0, 140, 255),
    cl.WALL: (0, 220, 230),
    cl.UNKNOWN: (120, 40, 0),
}
#: How much of the tint shows over the image.
ALPHA = 0.45


def render_overlay(color_bgr: np.ndarray, result) -> np.ndarray:
    """``result``: a detector FrameResult (grid labels, hazards, status)."""
    img = np.ascontiguousarray(color_bgr).copy()
    h, w = img.shape[:2]
    labels = result.labels
    step = max(1, w // labels.shape[1])
    full = cl.upsample_labels(labels, step, (h, w))
    tint = np.zeros_like(img)
    for lab, bgr in TINT_BGR.items():
        tint[full == lab] = bgr
    m = full != cl.OTHER
    img[m] = (img[m] * (1 - ALPHA) + tint[m] * ALPHA).astype(np.uint8)
    # Outline the hazard regions so they stand out from the tint.
    for lab in (cl.OBSTACLE, cl.DROP_OFF, cl.OVERHANG, cl.WALL):
        mask = (full == lab).astype(np.uint8)
        if mask.any():
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, TINT_BGR[lab], 2)
    lines = [f"status: {result.status}  floor visible: {result.floor_visible}"]
    if result.plane is not None:
        p, r = result.plane.angles_deg()
        lines.append(f"floor: h {result.plane.height_m:.2f} m  pitch {p:.1f}  roll {r:.1f}  ({result.plane.source})")
    if result.clear_ahead_m is not None:
        lines.append(f"clear ahead: {result.clear_ahead_m:.2f} m")
    if result.head_in_view is False:
        lines.append("head height not in view")
    hazards = list(result.hazards) or [c for c in result.candidates]
    for hz in hazards:
        lines.append(f"{hz.sector}: {hz.kind} {hz.distance_m:.2f} m, {hz.bearing_deg:+.0f} deg, h {hz.height_m:.2f} m")
    if not hazards:
        lines.append("no hazard")
    y = 18
    box_h = 18 * len(lines) + 6
    cv2.rectangle(img, (0, 0), (min(w, 470), box_h), (0, 0, 0), -1)
    for line in lines:
        cv2.putText(img, line, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        y += 18
    return img


def write_overlay(color_bgr: np.ndarray, result, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), render_overlay(color_bgr, result)):
        raise OSError(f"overlay: could not write {out}")
    return out
