"""The drag constant and the flights' states fitted to noisy tracked flights."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.ballistics import BALLS, FlightModel
from pipeline.core.flight_fit import SIGNIFICANCE, fit_drag, fit_states

NOISE_M = 0.001


def _flights(k: float, n: int = 30, rate: float = 200.0, seed: int = 0):
    """Flights of throws like a lab's (3-8 m/s, 0.4-0.9 s tracked) with 1 mm marker noise, and their states."""
    rng = np.random.default_rng(seed)
    model = FlightModel(k)
    out, states = [], []
    for _ in range(n):
        p0 = np.array([0.2, 0.1, 1.5]) + rng.normal(0, 0.05, 3)
        v0 = np.array([rng.uniform(3, 7), rng.uniform(-1, 1), rng.uniform(2, 4)])
        t = np.arange(0.01, model.descent_time(p0, v0, 0.3)[0], 1 / rate)
        out.append((t, model.positions(p0, v0, t)[0] + rng.normal(0, NOISE_M, (len(t), 3))))
        states.append((p0, v0))
    return out, states


@pytest.mark.parametrize("k", [BALLS["tennis"], BALLS["baseball"]])
def test_drag_is_recovered_within_its_standard_error(k):
    flights, states = _flights(k, seed=1)
    fit = fit_drag(flights)
    assert fit.significant and abs(fit.drag - k) < 4 * fit.sigma
    assert fit.sigma < 0.02 * k  # 30 flights pin k to a few percent of a baseball's
    # residuals are the marker noise (3-D RMS of 1 mm per axis), the drag-free ones far above it
    assert np.median(fit.rms) == pytest.approx(np.sqrt(3) * NOISE_M, rel=0.1)
    assert np.median(fit.rms_drag_free) > 2 * np.median(fit.rms)
    v_err = np.array([np.linalg.norm(fit.v0[i] - s[1]) for i, s in enumerate(states)])
    assert np.median(v_err) < 0.01  # m/s: the states are the throws' own


def test_the_standard_error_is_calibrated():
    z = [
        (f.drag - BALLS["tennis"]) / f.sigma
        for f in (fit_drag(_flights(BALLS["tennis"], 12, seed=s)[0]) for s in range(8))
    ]
    assert abs(np.mean(z)) < 1.5 and 0.4 < np.std(z) < 2.0, z


def test_drag_free_flights_are_not_significant():
    fit = fit_drag(_flights(0.0, seed=2)[0])
    assert not fit.significant and abs(fit.drag) < SIGNIFICANCE * fit.sigma
    assert np.allclose(fit.rms, fit.rms_drag_free)  # the states are the drag-free ones


def test_contact_at_the_end_and_a_bounced_flight_do_not_bias_the_drag():
    k = BALLS["tennis"]
    flights, _ = _flights(k, seed=3)
    t, p = flights[0]  # the ball stops in the basket: its last 5 samples lie still
    p = p.copy()
    p[-5:] = p[-6] + np.random.default_rng(4).normal(0, NOISE_M, (5, 3))
    t2, p2 = flights[1]  # a rim: the second half of the flight is another flight
    p2 = p2.copy()
    half = len(t2) // 2
    p2[half:] += np.column_stack([np.zeros(len(t2) - half), np.zeros(len(t2) - half), -2.0 * (t2[half:] - t2[half])])
    fit = fit_drag([(t, p), (t2, p2), *flights[2:]])
    assert abs(fit.drag - k) < 4 * fit.sigma
    assert fit.samples[0] <= len(t) - 5  # cut at the contact
    assert fit.samples[1] <= half + 1 or not fit.used[1]


def test_states_for_a_known_drag():
    k = BALLS["tennis"]
    flights, states = _flights(k, n=3, seed=5)
    p0, v0, rms = fit_states(flights, k)
    for i, (p, v) in enumerate(states):
        assert np.linalg.norm(p0[i] - p) < 0.002 and np.linalg.norm(v0[i] - v) < 0.02
    assert np.all(rms < 2 * np.sqrt(3) * NOISE_M)
    with pytest.raises(ValueError, match="no flights to fit"):
        fit_drag([])
