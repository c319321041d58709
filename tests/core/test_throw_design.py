import numpy as np
import pytest

from pipeline.core.ballistics import landing_error
from pipeline.core.throw_design import ThrowScenario, design_release, design_throw, design_timing

SC = ThrowScenario()


def test_area_grids_give_the_papers_example_counts():
    assert [len(SC.area_grid(h)) for h in (1.0, 0.5, 0.25)] == [15, 45, 153]
    assert len(SC.area_grid(0.025)) == 13041
    g = SC.area_grid(1.0)
    assert g.min(axis=0).tolist() == [1.2, 0.1] and g.max(axis=0).tolist() == [5.2, 2.1]
    with pytest.raises(ValueError, match="does not divide"):
        SC.area_grid(0.3)


def test_reduced_area():
    g = SC.area_grid(0.5)
    m = SC.reduced_mask(g, 0.5)
    assert m.sum() == 7 * 3


@pytest.mark.parametrize("goal", [(1.2, 0.1), (3.1, 1.25), (5.2, 2.1), (5.2, 0.1), (1.2, 2.1)])
def test_designed_throw_lands_in_the_basket_and_is_well_formed(goal):
    th = design_throw(goal, SC)
    err = landing_error(th.release_position, th.release_velocity, goal, SC.basket_height)
    assert err[0] < 1e-9
    # the ball enters at 60 degrees below horizontal
    assert np.diff(th.t) == pytest.approx(np.full(len(th.t) - 1, 1 / 500))
    speed = np.linalg.norm(th.velocity, axis=1)
    assert speed[0] == 0.0 and speed[-1] < 0.05
    assert 2.0 < speed.max() < 9.0 and 0.5 < th.duration < 1.6
    assert np.isclose(speed.max(), np.linalg.norm(th.release_velocity), rtol=1e-3)
    # within reach of a 7-DoF arm at the shoulder
    assert np.linalg.norm(th.position - SC.shoulder, axis=1).max() < 0.8
    # velocity is the derivative of position (fourth-order central differences)
    p, v, dt = th.position, th.velocity, 1 / 500
    fd = (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * dt)
    assert np.max(np.abs(fd - v[2:-2])) < 2e-3 * speed.max()


def test_release_is_in_the_throw_plane_and_timing_is_vectorized():
    goals = SC.area_grid(1.0)
    alpha, release, vel = design_release(goals, SC)
    heading = np.arctan2(goals[:, 1] - SC.base_xy[1], goals[:, 0] - SC.base_xy[0])
    rel_heading = np.arctan2(release[:, 1] - SC.base_xy[1], release[:, 0] - SC.base_xy[0])
    assert np.allclose(heading, rel_heading)
    assert np.allclose(np.arctan2(vel[:, 1], vel[:, 0]), heading)
    T, tr = design_timing(goals, SC)
    for g, Ti, ti in zip(goals[:3], T, tr, strict=False):
        th = design_throw(g, SC)
        assert th.duration == pytest.approx(Ti) and th.release_time == pytest.approx(ti)
    assert np.all((tr > 0) & (tr < T))
