"""Flight with quadratic air drag (FlightModel, pipeline.core.drag) against a dense adaptive reference."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.core import ballistics as b
from pipeline.core.ballistics import BALLS, DRAG_FREE, FlightModel

TENNIS = FlightModel(BALLS["tennis"])
# RK4 with a step of 1/128 s on a ball (k |v| < 1 /s): far below this over a few seconds (the reference
# itself is good to 1e-12); a wrong step or force is off by millimetres
ATOL_M = 1e-8


def _reference(k: float, p0, v0, t_end: float, t_eval=None, height: float | None = None):
    def f(_t, y):
        v = y[3:]
        return np.r_[v, -k * np.linalg.norm(v) * v - [0.0, 0.0, b.GRAVITY]]

    events = None
    if height is not None:

        def down(_t, y):
            return y[2] - height

        down.terminal, down.direction = True, -1
        events = down
    return solve_ivp(f, (0.0, t_end), np.r_[p0, v0], method="DOP853", rtol=1e-12, atol=1e-13, t_eval=t_eval,
                     events=events)  # fmt: skip


def _throws(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(1.0, 1.8, n)])
    v = np.column_stack([rng.uniform(2, 9, n), rng.uniform(-2, 2, n), rng.uniform(-0.5, 5, n)])
    return p, v


def test_tennis_and_baseball_constants():
    # k = rho Cd A / (2 m): 1.204 * 0.55 * pi 0.0335^2 / 0.114 and 1.204 * 0.35 * pi 0.037^2 / 0.29
    assert BALLS["tennis"] == pytest.approx(0.02048, abs=1e-5)
    assert BALLS["baseball"] == pytest.approx(0.00625, abs=1e-5)
    assert BALLS["none"] == 0.0


@pytest.mark.parametrize("k", [BALLS["tennis"], BALLS["baseball"], 0.14])
def test_states_match_an_adaptive_integrator(k):
    model = FlightModel(k)
    p, v = _throws(4, seed=1)
    t = np.array([0.0, 0.003, 0.21, 0.5, 0.5001, 1.3, 2.0])
    pos, vel = model.states(p, v, t[::-1])  # any order
    for i in range(len(p)):
        ref = _reference(k, p[i], v[i], 2.0, t_eval=t)
        assert np.max(np.abs(pos[i][::-1] - ref.y[:3].T)) < ATOL_M
        assert np.max(np.abs(vel[i][::-1] - ref.y[3:].T)) < ATOL_M * 10


def test_backwards_in_time_returns_to_the_start():
    p, v = _throws(3, seed=2)
    back_p, back_v = TENNIS.states(p, v, [-0.4])
    fwd = TENNIS.states(back_p[:, 0], back_v[:, 0], [0.4])[0][:, 0]
    assert np.max(np.abs(fwd - p)) < ATOL_M


@pytest.mark.parametrize("k", [BALLS["tennis"], 0.14])
def test_descent_through_a_height_matches_the_reference_event(k):
    model = FlightModel(k)
    p, v = _throws(6, seed=3)
    tau, pos, vel = model.descent(p, v, 0.3)
    for i in range(len(p)):
        ref = _reference(k, p[i], v[i], 10.0, height=0.3)
        assert tau[i] == pytest.approx(ref.t_events[0][0], abs=1e-9)
        assert np.max(np.abs(pos[i] - ref.y_events[0][0][:3])) < ATOL_M
        assert vel[i, 2] < 0
    # drag keeps a throw on the vertical plane of its release velocity, and shortens it
    u = v[:, :2] / np.linalg.norm(v[:, :2], axis=1, keepdims=True)
    d = pos[:, :2] - p[:, :2]
    assert np.max(np.abs(d[:, 0] * u[:, 1] - d[:, 1] * u[:, 0])) < 1e-12
    assert np.all(np.linalg.norm(d, axis=1) < np.linalg.norm(DRAG_FREE.landing_point(p, v, 0.3) - p[:, :2], axis=1))


def test_a_ball_that_never_comes_up_to_the_height_has_no_landing():
    assert np.isnan(TENNIS.descent_time([[0, 0, 0.0]], [[1.0, 0, 1.0]], 2.0)[0])
    assert np.all(np.isnan(TENNIS.landing_point([[0, 0, 0.0]], [[1.0, 0, -1.0]], 0.5)))
    assert np.isinf(TENNIS.landing_error([[0, 0, 0.0]], [[1.0, 0, 1.0]], [[1.0, 0.0]], 2.0)[0])


def test_drag_free_model_is_the_closed_forms_bit_for_bit():
    p, v = _throws(20, seed=4)
    t = np.linspace(0, 1, 7)
    assert np.array_equal(DRAG_FREE.positions(p, v, t), b.flight(p, v, t))
    assert np.array_equal(DRAG_FREE.landing_point(p, v, 0.3), b.landing_point(p, v, 0.3))
    assert np.array_equal(DRAG_FREE.descent_time(p, v, 0.3), b.descent_time(p, v, 0.3))
    goals = b.landing_point(p, v, 0.3) + 0.1
    assert np.array_equal(DRAG_FREE.speed_scale_to_reach(p, v, goals, 0.3), b.speed_scale_to_reach(p, v, goals, 0.3))


def test_speed_scale_with_drag_reaches_the_target_distance():
    p, v = _throws(40, seed=5)
    rng = np.random.default_rng(6)
    target = DRAG_FREE.landing_point(p, v, 0.3) + rng.normal(0, 0.3, (40, 2))
    a = TENNIS.speed_scale_to_reach(p, v, target, 0.3)
    a0 = DRAG_FREE.speed_scale_to_reach(p, v, target, 0.3)
    ok = np.isfinite(a0)
    assert np.all(np.isfinite(a[ok])) and np.all(a[ok] > a0[ok])  # drag needs a faster throw
    land = TENNIS.landing_point(p[ok], v[ok] * a[ok, None], 0.3)
    u = v[ok, :2] / np.linalg.norm(v[ok, :2], axis=1, keepdims=True)
    assert np.max(np.abs(np.sum((land - target[ok]) * u, axis=1))) < 1e-9
    # a dense search over the scale agrees
    k = int(np.nonzero(ok)[0][0])
    scales = a[k] * np.linspace(0.99, 1.01, 4001)
    dense = TENNIS.landing_error(np.repeat(p[k : k + 1], len(scales), 0), v[k] * scales[:, None], target[k], 0.3)
    assert scales[np.argmin(dense)] == pytest.approx(a[k], rel=1e-5)
    # no scale reaches a target behind the throw
    assert np.isnan(TENNIS.speed_scale_to_reach(p[:1], v[:1], p[:1, :2] - v[:1, :2], 0.3)[0])


def test_sampled_flight_ends_exactly_at_the_height():
    dt, pos = TENNIS.sampled([0, 0, 1.5], [5.0, 0.5, 3.0], 0.3, 100.0)
    assert pos[-1, 2] == pytest.approx(0.3, abs=ATOL_M) and np.all(np.diff(dt) > 0)
    assert np.allclose(np.diff(dt)[:-1], 0.01)


def test_bad_models():
    with pytest.raises(b.BallisticsError, match="drag constant must be a number from 0 to 10 1/m, got -0.1"):
        FlightModel(-0.1)
    with pytest.raises(b.BallisticsError, match="drag constant must be a number from 0 to 10 1/m, got nan"):
        FlightModel(float("nan"))
    with pytest.raises(b.BallisticsError, match="gravity must be a positive number"):
        FlightModel(0.02, 0.0)
