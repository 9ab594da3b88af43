"""Traffic light state from the colour of the detected light's crop (pure).

Lit lamps are bright and saturated; we count such pixels in the red and green hue bands (amber
counts as red: do not start crossing on amber). The state is trusted only when one colour clearly
dominates, enough pixels are lit and the light is big enough to read; otherwise "unknown".
A pedestrian signal can differ from the vehicle light: the decision uses a light only as a
*reason to wait* unless it is confidently green AND the traffic check agrees (see decision.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

LightState = Literal["red", "green", "unknown"]

#: OpenCV hue is 0-179. Red wraps around 0; amber (~15-35) is folded into red (= do not go).
RED_HUE_RANGES = ((0, 35), (160, 180))
GREEN_HUE_RANGE = (40, 100)
#: A lit lamp: saturated and bright.
MIN_SATURATION = 90
MIN_VALUE = 150
#: Below this box height the lamp is a few pixels: colour is not readable.
MIN_LIGHT_HEIGHT_PX = 12
#: Lit pixels needed (share of the crop) and how much one colour must dominate the other.
MIN_LIT_FRACTION = 0.02
MIN_DOMINANCE = 0.8
#: Confidence needed before the decision trusts a light state.
TRUST_CONFIDENCE = 0.7


@dataclass
class LightReading:
    state: LightState
    confidence: float
    reason: str

    @property
    def trusted(self) -> bool:
        return self.state != "unknown" and self.confidence >= TRUST_CONFIDENCE


def read_light(bgr: np.ndarray, box_xyxy) -> LightReading:
    """Read the state of a traffic light whose box is ``box_xyxy`` in ``bgr``."""
    h_img, w_img = bgr.shape[:2]
    x1, y1, x2, y2 = (int(round(v)) for v in box_xyxy)
    x1, y1, x2, y2 = max(0, x1), max(0, y1), min(w_img, x2), min(h_img, y2)
    if y2 - y1 < MIN_LIGHT_HEIGHT_PX or x2 - x1 < 3:
        return LightReading("unknown", 0.0, f"light too small to read ({y2 - y1} px < {MIN_LIGHT_HEIGHT_PX})")
    hsv = cv2.cvtColor(bgr[y1:y2, x1:x2], cv2.COLOR_BGR2HSV)
    hue, sat, val = hsv[..., 0].astype(int), hsv[..., 1], hsv[..., 2]
    lit = (sat >= MIN_SATURATION) & (val >= MIN_VALUE)
    red = np.zeros_like(lit)
    for lo, hi in RED_HUE_RANGES:
        red |= (hue >= lo) & (hue < hi)
    green = (hue >= GREEN_HUE_RANGE[0]) & (hue < GREEN_HUE_RANGE[1])
    n_red, n_green = int(np.sum(lit & red)), int(np.sum(lit & green))
    total = lit.size
    lit_n = n_red + n_green
    if lit_n < MIN_LIT_FRACTION * total:
        return LightReading("unknown", 0.0, f"no lit lamp ({lit_n} lit px of {total})")
    dominance = max(n_red, n_green) / lit_n
    state: LightState = "red" if n_red >= n_green else "green"
    # Confidence grows with dominance and with how much of the crop is lit (saturates at 10%).
    lit_term = min(1.0, lit_n / (0.1 * total))
    confidence = float(np.clip((dominance - 0.5) / 0.5, 0, 1) * (0.5 + 0.5 * lit_term))
    if dominance < MIN_DOMINANCE:
        return LightReading("unknown", confidence, f"mixed colours (red {n_red}, green {n_green} px)")
    return LightReading(state, confidence, f"{state}: {max(n_red, n_green)} lit px, dominance {dominance:.2f}")
