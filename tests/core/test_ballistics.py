import numpy as np
import pytest

from pipeline.core import ballistics as b


def test_flight_matches_closed_form():
    p0, v0 = np.array([0.1, 0.2, 1.0]), np.array([3.0, 1.0, 4.0])
    t = np.linspace(0, 1, 11)
    pos = b.flight(p0, v0, t)[0]
    assert np.allclose(pos[:, 0], 0.1 + 3 * t) and np.allclose(pos[:, 1], 0.2 + t)
    assert np.allclose(pos[:, 2], 1.0 + 4 * t - 0.5 * 9.81 * t**2)


def test_descent_time_and_landing():
    p0, v0 = np.array([[0.0, 0.0, 1.0]]), np.array([[2.0, 0.0, 3.0]])
    tau = b.descent_time(p0, v0, 0.3)[0]
    assert 1.0 + 3 * tau - 0.5 * 9.81 * tau**2 == pytest.approx(0.3)
    assert 3 - 9.81 * tau < 0  # descending
    assert b.landing_point(p0, v0, 0.3)[0] == pytest.approx([2 * tau, 0.0])
    assert b.landing_error(p0, v0, [[2 * tau, 0.05]], 0.3)[0] == pytest.approx(0.05)
    # a ball thrown from below the opening that never rises to it never lands in it
    assert np.isinf(b.landing_error([[0, 0, 0]], [[1, 0, 1]], [[1, 0]], 2.0)[0])


def test_velocity_for_entry_hits_target_at_entry_angle():
    release = np.array([[0.0, 0.0, 1.0], [0.5, 0.1, 0.9]])
    target = np.array([[3.0, 1.0, 0.3], [5.2, 2.1, 0.3]])
    v = b.velocity_for_entry(release, target, np.radians(60))
    land = b.landing_point(release, v, 0.3)
    assert np.allclose(land, target[:, :2], atol=1e-12)
    tau = b.descent_time(release, v, 0.3)
    vz_end = v[:, 2] - 9.81 * tau
    angle = np.degrees(np.arctan2(-vz_end, np.linalg.norm(v[:, :2], axis=1)))
    assert np.allclose(angle, 60.0)


def test_bad_inputs():
    with pytest.raises(b.BallisticsError, match=r"release must have 3 coordinates \(x, y, z\), got shape \(1, 2\)"):
        b.flight([0, 0], [0, 0, 0], [0])
    with pytest.raises(b.BallisticsError, match="no throw enters the target at 10.0 deg"):
        b.velocity_for_entry([[0, 0, 0]], [[1, 0, -5]], np.radians(10))


def test_speed_scale_to_reach_against_a_dense_search():
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(1.2, 1.8, 50)])
    v = np.column_stack([rng.uniform(2, 5, 50), rng.uniform(-1, 1, 50), rng.uniform(-0.5, 3, 50)])
    target = b.landing_point(p, v, 0.3) + rng.normal(0, 0.2, (50, 2))
    a = b.speed_scale_to_reach(p, v, target, 0.3)
    assert np.all(np.isfinite(a))
    scales = np.linspace(0.5, 1.5, 200_001)
    for k in range(0, 50, 7):  # dense reference: the scale whose landing is nearest the target
        land = b.landing_point(np.repeat(p[k : k + 1], len(scales), 0), v[k] * scales[:, None], 0.3)
        best = scales[np.nanargmin(np.linalg.norm(land - target[k], axis=1))]
        assert a[k] == pytest.approx(best, abs=2e-5)
    # the scaled throw lands at the target's distance along its own direction
    land = b.landing_point(p, v * a[:, None], 0.3)
    u = v[:, :2] / np.linalg.norm(v[:, :2], axis=1, keepdims=True)
    assert np.allclose(np.sum((land - target) * u, axis=1), 0, atol=1e-9)


def test_speed_scale_to_reach_refuses_what_no_speed_reaches():
    p, v = np.array([[0.0, 0, 1.5]] * 3), np.array([[3.0, 0, 1.0], [3.0, 0, 3.0], [3.0, 0, -2.0]])
    target = np.array([[-2.0, 0], [0.15, 0], [3.0, 0]])
    # behind the throw; so near that the ball would still be rising there; above the line of a downward throw
    a = b.speed_scale_to_reach(p, v, target, 1.6)
    assert np.all(np.isnan(a))
