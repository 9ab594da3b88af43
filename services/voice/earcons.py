"""Earcons: a parking-sensor tone for the nearest hazard and a distinct "cannot judge" motif.

Pure numpy. The hazard tone is a short sine beep repeated with a period that shrinks as the
hazard gets closer (:func:`beep_period_s`), constant-power panned by the hazard's bearing
(positive bearing = right, the camera's x axis). Closer than ``CONTINUOUS_M`` it becomes one
continuous tone, as parking sensors do, so "very close" can not be confused with "slow beeps".

The "crossing assistant cannot judge" motif is deliberately unlike the hazard beep: a lower,
two-note falling square-ish tone, centred, so a user learns "this is not a hazard, this is
'I don't know'".

:class:`HazardTone` renders the tone chunk by chunk with persistent phase, so the node can
stream it and change distance/bearing between 20 ms chunks without clicks or lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SAMPLE_RATE_HZ = 22050  # same rate as espeak-ng's output
#: Beep pitch: 1 kHz sits where hearing is most sensitive and does not mask speech formants much.
BEEP_HZ = 1000.0
BEEP_S = 0.06  # long enough to localise left/right, short enough to count
#: Distance range of the tone: beyond MAX_M no tone (nothing close enough to matter while
#: walking at ~1.2 m/s, that is ~2.5 s away); at MIN_PERIOD at CONTINUOUS_M and closer.
MAX_DISTANCE_M = 3.0
CONTINUOUS_M = 0.5
MAX_PERIOD_S = 1.0  # at MAX_DISTANCE_M: one beep a second
MIN_PERIOD_S = 0.12  # just above CONTINUOUS_M: ~8 beeps a second, still countable
RAMP_S = 0.005  # 5 ms raised-cosine on/off ramps: no clicks
AMPLITUDE = 0.5  # leaves headroom when mixed with speech
#: "Cannot judge" motif: two notes falling a fifth, 0.18 s each, with odd harmonics.
UNKNOWN_NOTES_HZ = (523.25, 349.23)
UNKNOWN_NOTE_S = 0.18
UNKNOWN_GAP_S = 0.04
#: Motif peak (fundamental + harmonics peak at ~1.53x): 0.3 x 1.53 = 0.46, so motif + hazard
#: tone (0.5) stays below full scale when both play at once.
UNKNOWN_GAIN = 0.3


def beep_period_s(distance_m: float | None) -> float | None:
    """Seconds between beep onsets for a hazard at ``distance_m``; None: no tone; 0: continuous."""
    if distance_m is None or not math.isfinite(distance_m) or distance_m > MAX_DISTANCE_M:
        return None
    if distance_m <= CONTINUOUS_M:
        return 0.0
    frac = (distance_m - CONTINUOUS_M) / (MAX_DISTANCE_M - CONTINUOUS_M)
    return MIN_PERIOD_S + frac * (MAX_PERIOD_S - MIN_PERIOD_S)


def pan_gains(bearing_deg: float | None) -> tuple[float, float]:
    """Constant-power (left, right) gains; -90 deg fully left, +90 fully right, None centred."""
    b = 0.0 if bearing_deg is None or not math.isfinite(bearing_deg) else max(-90.0, min(90.0, bearing_deg))
    theta = (b + 90.0) / 180.0 * (math.pi / 2)  # 0 .. pi/2
    return math.cos(theta), math.sin(theta)


def _ramp(n: int, sr: int) -> np.ndarray:
    k = min(n // 2, int(RAMP_S * sr))
    env = np.ones(n, dtype=np.float32)
    if k > 0:
        r = 0.5 - 0.5 * np.cos(np.linspace(0, math.pi, k, dtype=np.float32))
        env[:k] = r
        env[-k:] = r[::-1]
    return env


def stereo(mono: np.ndarray, bearing_deg: float | None) -> np.ndarray:
    gl, gr = pan_gains(bearing_deg)
    return np.stack([mono * gl, mono * gr], axis=1).astype(np.float32)


def beep(bearing_deg: float | None = None, sr: int = SAMPLE_RATE_HZ, freq_hz: float = BEEP_HZ,
         duration_s: float = BEEP_S) -> np.ndarray:
    n = int(duration_s * sr)
    t = np.arange(n, dtype=np.float32) / sr
    mono = AMPLITUDE * np.sin(2 * math.pi * freq_hz * t) * _ramp(n, sr)
    return stereo(mono.astype(np.float32), bearing_deg)


def unknown_motif(sr: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """The 'crossing assistant cannot judge' earcon, centred, (N, 2) float32."""
    parts = []
    n = int(UNKNOWN_NOTE_S * sr)
    t = np.arange(n, dtype=np.float32) / sr
    for f in UNKNOWN_NOTES_HZ:
        # fundamental + 3rd and 5th harmonics: a hollow, clarinet-like timbre, unlike the sine beep
        wave = np.sin(2 * math.pi * f * t) + np.sin(2 * math.pi * 3 * f * t) / 3 + np.sin(2 * math.pi * 5 * f * t) / 5
        parts.append(UNKNOWN_GAIN * wave * _ramp(n, sr))
        parts.append(np.zeros(int(UNKNOWN_GAP_S * sr), dtype=np.float32))
    return stereo(np.concatenate(parts).astype(np.float32), None)


def hazard_pattern(distance_m: float, bearing_deg: float | None, duration_s: float,
                   sr: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """``duration_s`` of the hazard tone at a fixed distance and bearing (for files and tests)."""
    tone = HazardTone(sr)
    return tone.render(int(duration_s * sr), distance_m, bearing_deg)


class HazardTone:
    """Stateful renderer: beep onsets keep their rhythm across chunks, parameters may change."""

    def __init__(self, sr: int = SAMPLE_RATE_HZ) -> None:
        self.sr = sr
        self._since_onset = 0  # samples since the current beep started; large: ready to beep
        self._phase = 0.0
        self._beep_n = int(BEEP_S * sr)
        self._ramp = _ramp(self._beep_n, sr)
        self._reset_ready()

    def _reset_ready(self) -> None:
        self._since_onset = 10 ** 9

    def reset(self) -> None:
        """No hazard any more: the next hazard beeps at once."""
        self._reset_ready()

    def render(self, n: int, distance_m: float | None, bearing_deg: float | None) -> np.ndarray:
        out = np.zeros(n, dtype=np.float32)
        period = beep_period_s(distance_m)
        if period is None:
            self._reset_ready()
            return stereo(out, bearing_deg)
        w = 2 * math.pi * BEEP_HZ / self.sr
        if period == 0.0:  # continuous
            idx = np.arange(n, dtype=np.float64)
            out[:] = AMPLITUDE * np.sin(self._phase + w * idx)
            self._phase = float((self._phase + w * n) % (2 * math.pi))
            self._since_onset = 0
            return stereo(out, bearing_deg)
        period_n = max(self._beep_n + 1, int(period * self.sr))
        i = 0
        while i < n:
            if self._since_onset >= period_n:
                self._since_onset = 0
            pos = self._since_onset
            if pos < self._beep_n:
                k = min(self._beep_n - pos, n - i)
                t = np.arange(pos, pos + k, dtype=np.float32) / self.sr
                out[i:i + k] = AMPLITUDE * np.sin(2 * math.pi * BEEP_HZ * t) * self._ramp[pos:pos + k]
            else:
                k = min(period_n - pos, n - i)
            i += k
            self._since_onset += k
        return stereo(out, bearing_deg)


# -- analysis (bench and tests listen with these) ----------------------------------------------------

@dataclass
class EarconAnalysis:
    onsets_s: list[float]
    mean_period_s: float | None
    left_rms: float
    right_rms: float

    @property
    def pan(self) -> float:
        """-1 fully left .. +1 fully right (from the channel energies)."""
        total = self.left_rms ** 2 + self.right_rms ** 2
        if total == 0:
            return 0.0
        return (self.right_rms ** 2 - self.left_rms ** 2) / total


def analyse(samples: np.ndarray, sr: int = SAMPLE_RATE_HZ, threshold: float = 0.05) -> EarconAnalysis:
    """Beep onsets (rising edges of the envelope), their mean period and the channel levels."""
    x = np.asarray(samples, dtype=np.float32)
    if x.ndim == 1:
        x = np.stack([x, x], axis=1)
    if np.issubdtype(np.asarray(samples).dtype, np.integer):
        x = x / 32768.0
    mono = np.abs(x).max(axis=1)
    win = max(1, int(0.002 * sr))  # 2 ms envelope smoothing
    env = np.convolve(mono, np.ones(win) / win, mode="same")
    on = env > threshold
    rising = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    if on[0]:
        rising = np.concatenate([[0], rising])
    # merge edges closer than 20 ms (ripple inside one beep)
    onsets: list[int] = []
    for r in rising:
        if not onsets or r - onsets[-1] > 0.02 * sr:
            onsets.append(int(r))
    onsets_s = [o / sr for o in onsets]
    period = float(np.mean(np.diff(onsets_s))) if len(onsets_s) >= 2 else None
    left = float(np.sqrt(np.mean(x[:, 0] ** 2))) if len(x) else 0.0
    right = float(np.sqrt(np.mean(x[:, 1] ** 2))) if len(x) else 0.0
    return EarconAnalysis(onsets_s, period, left, right)


def to_int16(samples: np.ndarray) -> np.ndarray:
    return (np.clip(samples, -1.0, 1.0) * 32767).astype(np.int16)
