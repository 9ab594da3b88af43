"""Listen to the earcons with numbers: beep rate follows distance, pan follows bearing."""

import numpy as np
import pytest

from services.voice import earcons as E


def test_period_rises_as_hazard_closes():
    distances = [2.9, 2.0, 1.5, 1.0, 0.6]
    periods = [E.beep_period_s(d) for d in distances]
    assert all(a > b for a, b in zip(periods, periods[1:]))
    assert E.beep_period_s(E.MAX_DISTANCE_M + 0.1) is None  # out of range: no tone
    assert E.beep_period_s(0.3) == 0.0  # continuous
    assert E.beep_period_s(None) is None


@pytest.mark.parametrize("distance", [2.5, 1.5, 0.8])
def test_rendered_rate_matches_intended_period(distance):
    sig = E.hazard_pattern(distance, 0.0, 4.0)
    a = E.analyse(sig)
    assert a.mean_period_s == pytest.approx(E.beep_period_s(distance), rel=0.03)


def test_rate_survives_chunked_rendering_with_changes():
    tone = E.HazardTone()
    n = int(0.02 * E.SAMPLE_RATE_HZ)
    chunks = [tone.render(n, 2.0, 0.0) for _ in range(150)]  # 3 s in 20 ms chunks
    a = E.analyse(np.concatenate(chunks))
    assert a.mean_period_s == pytest.approx(E.beep_period_s(2.0), rel=0.03)


@pytest.mark.parametrize("bearing,sign", [(-60.0, -1), (0.0, 0), (45.0, 1), (90.0, 1)])
def test_pan_follows_bearing(bearing, sign):
    a = E.analyse(E.hazard_pattern(1.5, bearing, 2.0))
    if sign == 0:
        assert abs(a.pan) < 0.01
    else:
        assert np.sign(a.pan) == sign and abs(a.pan) > 0.3
    gl, gr = E.pan_gains(bearing)
    assert gl ** 2 + gr ** 2 == pytest.approx(1.0)  # constant power: loudness does not jump


def test_unknown_motif_is_distinct_from_hazard_beep():
    motif = E.unknown_motif()
    beep = E.beep(0.0)
    assert len(motif) > 3 * len(beep)  # longer
    spec = np.abs(np.fft.rfft(motif[:, 0]))
    freqs = np.fft.rfftfreq(len(motif), 1 / E.SAMPLE_RATE_HZ)
    peak = freqs[np.argmax(spec)]
    assert abs(peak - E.BEEP_HZ) > 300  # different pitch
    a = E.analyse(motif)
    assert abs(a.pan) < 0.01  # centred: it is not "something on the left"


def test_no_clipping_and_int16():
    motif = E.unknown_motif()
    mixed = E.hazard_pattern(0.3, 0.0, len(motif) / E.SAMPLE_RATE_HZ)[: len(motif)] + motif
    assert np.abs(mixed).max() < 1.0  # both at once still below full scale
    sig = E.to_int16(mixed)
    assert sig.dtype == np.int16 and sig.shape[1] == 2
