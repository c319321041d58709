import numpy as np

from pipeline.core.segmentation import movements


def _profile(rate=200.0):
    """Rest 1 s, a 0.8 s bell-shaped movement peaking at 3 m/s, rest 1 s, a slow 1 s move, rest."""
    t = np.arange(0, 5.0, 1 / rate)
    speed = np.zeros_like(t)
    for t0, dur, peak in ((1.0, 0.8, 3.0), (2.8, 1.0, 0.8)):
        x = (t - t0) / dur
        inside = (x > 0) & (x < 1)
        speed[inside] = peak * 16 * (x[inside] * (1 - x[inside])) ** 2
    return t, speed


def test_movements_between_rests():
    t, speed = _profile()
    spans = movements(t, speed, v_on=0.5, v_off=0.1, min_rest_s=0.15)
    assert len(spans) == 2
    (a, b), (c, d) = spans
    assert 1.0 < t[a] < 1.2 and 1.6 < t[b] < 1.8 and 2.8 < t[c] < 3.1


def test_noise_spikes_in_a_rest_do_not_join_movements():
    t, speed = _profile()
    clean = movements(t, speed, 0.5, 0.1, 0.15)
    noisy = speed.copy()
    rest = (t > 1.85) & (t < 2.75)
    idx = np.nonzero(rest)[0][::12]  # one-sample spikes every 60 ms through the rest between movements
    noisy[idx] = 0.13
    assert movements(t, noisy, 0.5, 0.1, 0.15) == clean
    # without bridging, the rest splits into runs shorter than min_rest_s and the first movement runs on
    merged = movements(t, noisy, 0.5, 0.1, 0.15, bridge_s=0.0)
    assert t[merged[0][1]] > 2.6
    # an excursion above v_on is a movement, however short
    short = speed.copy()
    short[(t > 2.2) & (t < 2.22)] = 0.9
    assert len(movements(t, short, 0.5, 0.1, 0.15)) == 3
