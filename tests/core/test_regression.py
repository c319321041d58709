import re

import numpy as np
import pytest

from pipeline.core import bspline
from pipeline.core.banded import band_from_dense
from pipeline.core.fit import SampleSet, normal_equations, solve_examples
from pipeline.core.regression import (
    SAME_GOAL,
    GoalRegressor,
    SynthesisError,
    extreme_eigenvalues,
    goal_groups,
    kernel_scales,
    kernel_scales_without,
    naive_solve,
    naive_system,
    tricube,
)
from pipeline.domain.library import library_samples


def test_tricube():
    assert tricube([0.0, 0.5, 1.0, -0.5, 2.0]).tolist() == pytest.approx([1.0, (1 - 0.125) ** 3, 0.0, 0.669921875, 0.0])


def test_kernel_scales_are_twice_the_nearest_neighbour_distance():
    q = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    assert kernel_scales(q).tolist() == [2.0, 2.0, 4.0]


@pytest.mark.parametrize("method", ["constant", "linear"])
def test_batched_solve_equals_naive_sparse_solve(demos_05m, library_05m, method):
    samples = library_samples(demos_05m, library_05m.frame)
    vw = library_05m.manifest.fit.velocity_weight
    goals = np.array([[3.1, 1.25], [1.2, 0.1], [5.05, 2.0], [2.33, 0.71]])
    batched, _ = library_05m.regressor.solve(goals, method)
    lib = library_05m
    for g, goal in enumerate(goals):
        ref = naive_solve(samples, lib.knots, lib.goals, lib.regressor.scales, goal, method, vw)
        normal, _ = naive_system(samples, lib.knots, lib.goals, lib.regressor.scales, goal, method, vw)
        a = normal.toarray()
        # both solve the normal equations backward stably: each within P eps cond of the exact solution
        tol = 2 * a.shape[0] * np.finfo(float).eps * np.linalg.cond(a) * np.linalg.norm(ref)
        assert tol < 1e-6 * np.linalg.norm(ref)  # the bound says something: well short of the solution itself
        assert np.linalg.norm(ref - batched[g]) <= tol


def _linear_family(goals):
    """Examples whose trajectories are exactly A(s) + B(s) q on the spline space: linear in the goal."""
    knots = bspline.clamped_knots([0.3, 0.6])
    rng = np.random.default_rng(5)
    nb = bspline.n_basis(knots)
    a, b = rng.normal(size=(nb, 3)), rng.normal(size=(2, nb, 3))
    t = np.linspace(0, 1, 200)
    coeff = a + np.einsum("gm,mkd->gkd", goals, b)
    pos = [bspline.evaluate(c, knots, t) for c in coeff]
    smp = SampleSet.from_examples([t] * len(goals), np.ones(len(goals)), pos)
    gram, rhs = normal_equations(smp, knots)
    reg = GoalRegressor(
        goals, kernel_scales(goals), band_from_dense(gram, 5), rhs, solve_examples(gram, rhs),
        tuple(map(str, range(len(goals)))),
    )  # fmt: skip
    system = lambda q, method: naive_system(smp, knots, goals, reg.scales, q, method)[0].toarray()  # noqa: E731
    return reg, lambda q: a + np.einsum("m,mkd->kd", q, b), system


def _tolerance(system, q, method, x):
    """What float64 guarantees of a backward-stable solve of the goal's normal equations: P eps cond |x|."""
    a = system(np.asarray(q, dtype=float), method)
    tol = 2 * a.shape[0] * np.finfo(float).eps * np.linalg.cond(a) * np.linalg.norm(x)
    assert tol < 1e-6 * np.linalg.norm(x)  # the bound says something
    return tol


def test_methods_on_a_goal_linear_family():
    gx, gy = np.meshgrid(np.arange(5.0), np.arange(3.0))
    goals = np.column_stack([gx.ravel(), gy.ravel()])
    reg, truth, system = _linear_family(goals)
    corner, inside = np.array([0.0, 0.0]), np.array([2.0, 1.0])
    lin, _ = reg.solve([corner, inside, [1.3, 0.4]], "linear")
    for c, q in zip(lin, [corner, inside, [1.3, 0.4]], strict=True):
        x = truth(np.asarray(q))
        assert np.linalg.norm(c - x) <= _tolerance(system, q, "linear", x)  # local linear model is exact
    const, w = reg.solve([corner, inside], "constant")
    x = truth(inside)
    assert np.linalg.norm(const[1] - x) <= _tolerance(system, inside, "constant", x)  # symmetric: no bias
    assert np.max(np.abs(const[0] - truth(corner))) > 1e-2  # one-sided neighbours: eq. (6) is biased
    # eq. (6) with identical per-example Grams is the weighted mean of the examples' coefficients
    x = truth(w[0] @ goals / w[0].sum())
    assert np.linalg.norm(const[0] - x) <= _tolerance(system, corner, "constant", x)
    blend, wb = reg.solve([corner], "blend")
    assert np.allclose(blend[0], np.einsum("i,ikd->kd", wb[0] / wb[0].sum(), reg.coefficients))
    near, wn = reg.solve([[3.9, 1.2]], "nearest")
    assert np.array_equal(near[0], reg.coefficients[9]) and wn[0, 9] == 1.0


def test_bad_inputs_have_exact_messages():
    with pytest.raises(SynthesisError, match="a library needs at least 2 examples with distinct goals, got 1"):
        kernel_scales([[1.0, 2.0]])
    with pytest.raises(SynthesisError, match=r"all 3 examples \('a' ...\) share one goal \(1, 1\)"):
        kernel_scales([[1.0, 1.0], [1.0, 1.0], [1.005, 1.0]], ids=["a", "b", "c"])
    # repeated throws at one target count once: radii from the other targets
    assert kernel_scales([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]]).tolist() == pytest.approx([2 * 2**0.5] * 3)
    gx, gy = np.meshgrid(np.arange(3.0), np.arange(2.0))
    reg, _, _ = _linear_family(np.column_stack([gx.ravel(), gy.ravel()]))
    with pytest.raises(
        SynthesisError,
        match=r"goal \(9, 9\) is outside the support of every example: the nearest, '5' at \(2, 1\), "
        r"is 10.63 away \(its kernel radius is 2\)",
    ):
        reg.solve([[9.0, 9.0]], "linear")
    with pytest.raises(SynthesisError, match="goal has 3 dimensions, the library's goals have 2"):
        reg.solve([[1.0, 1.0, 1.0]])
    with pytest.raises(SynthesisError, match="unknown method 'cubic'; choose one of constant, linear, blend, nearest"):
        reg.solve([[1.0, 1.0]], "cubic")
    with pytest.raises(SynthesisError, match="goal coordinates must be finite numbers"):
        reg.solve([[np.nan, 1.0]])


def test_collinear_support_is_an_error_for_linear():
    goals = np.column_stack([np.arange(4.0), np.zeros(4)])
    reg, _, _ = _linear_family(goals)
    with pytest.raises(
        SynthesisError, match=r"goal \(1.5, 0\): the examples that support it \(0, 1, 2, 3\) do not span"
    ):
        reg.solve([[1.5, 0.0]], "linear")
    reg.solve([[1.5, 0.0]], "constant")  # eq. (6) needs no spread


def test_compiled_kernel_helpers_equal_their_numpy_definitions():
    """Weights, support gathering, model offsets and the spread check, compiled, against the numpy
    expressions they replace: the same numbers, bit for bit (goals in 3-D, some outside every support)."""
    rng = np.random.default_rng(11)
    goals = rng.random((40, 3))
    reg = GoalRegressor(goals, kernel_scales(goals), np.zeros((40, 1, 1)), np.zeros((40, 1, 1)),
                        np.zeros((40, 1, 1)), tuple(map(str, range(40))))  # fmt: skip
    q = rng.random((300, 3)) * 1.6 - 0.3
    dense = tricube(np.linalg.norm(q[:, None, :] - goals[None], axis=2) / reg.scales)
    inside = dense > 0
    w, count = reg._kernel(q)
    assert (count == 0).any() and count.max() > count[count > 0].min()  # unsupported goals, uneven supports
    assert np.array_equal(w, dense) and np.array_equal(count, inside.sum(axis=1))
    support, ws = reg._supported(w)
    width = inside.sum(axis=1).max()
    ref = np.argsort(~inside, axis=1, kind="stable")[:, :width]
    assert np.array_equal(support, ref) and np.array_equal(ws, np.take_along_axis(dense, ref, axis=1))
    z = reg._design_offsets(q, support)
    diff = (goals[support] - q[:, None, :]) / np.median(reg.scales)
    assert np.array_equal(z, np.concatenate([np.ones((*support.shape, 1)), diff], axis=2))
    lam = np.linalg.eigvalsh(np.einsum("gi,gia,gib->gab", ws, z, z))
    expected = ~(lam[:, -1] < 1e10 * lam[:, 0])
    assert expected.any() and not expected.all()  # goals with 0-3 supporting examples are undetermined
    assert np.array_equal(reg.undetermined(q, w), expected)


@pytest.mark.parametrize("p", [1, 2, 3, 4])
def test_extreme_eigenvalues_match_lapack(p):
    """The compiled Jacobi extremes against ``eigvalsh``: random moments, exactly diagonal and zero
    matrices, and graded spectra down to 1e-12 (the spread check's threshold is 1e-10)."""
    rng = np.random.default_rng(p)
    m = rng.normal(size=(300, 6, p))
    a = np.einsum("gsi,gsj->gij", m, m)
    lam = np.linalg.eigvalsh(a)
    got = extreme_eigenvalues(a)
    scale = lam[:, -1:]
    assert np.allclose(got / scale, lam[:, [0, -1]] / scale, rtol=0, atol=1e-14)
    diag = np.stack([np.diag(rng.random(p)) for _ in range(5)] + [np.zeros((p, p))])
    d = np.diagonal(diag, axis1=1, axis2=2)
    assert np.array_equal(extreme_eigenvalues(diag), np.stack([d.min(axis=1), d.max(axis=1)], axis=1))
    if p > 1:
        q, _ = np.linalg.qr(rng.normal(size=(50, p, p)))
        spectrum = np.logspace(0, -12, p)
        graded = np.einsum("gij,j,gkj->gik", q, spectrum, q)
        got = extreme_eigenvalues(graded)
        assert np.allclose(got[:, 1], 1.0, rtol=1e-14) and np.allclose(got[:, 0], 1e-12, rtol=1e-3)


def _dense_groups(q: np.ndarray) -> np.ndarray:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    close = sp.csr_array(np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2) <= SAME_GOAL)
    _, labels = connected_components(close, directed=False)
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    return np.argsort(np.argsort(first))[inverse]


def _dense_scales(q: np.ndarray, k: int) -> np.ndarray:
    """Eq. (8) by its definition: every distance, each other target at its nearest member, the k-th."""
    group = _dense_groups(q)
    dist = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
    dist[group[:, None] == group[None, :]] = np.inf
    per_target = np.full((len(q), group.max() + 1), np.inf)
    np.minimum.at(per_target, (np.repeat(np.arange(len(q)), len(q)), np.tile(group, len(q))), dist.ravel())
    return 2.0 * np.sort(per_target, axis=1)[:, k - 1]


@pytest.mark.parametrize("seed", range(12))
def test_groups_and_radii_from_the_tree_are_the_dense_definitions(seed):
    """Scattered goals in 1-3 D, repeated throws (chains of near goals) and a regular grid (ties): the
    KD-tree's groups and radii are the dense definition's, bit for bit, for 1 to 3 neighbours."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 250))
    q = rng.uniform(0, 1, (n, int(rng.integers(1, 4))))
    if seed % 3 == 0:
        q = np.repeat(q[: n // 3 + 1], 3, axis=0)[:n] + rng.normal(0, 0.006, (n, q.shape[1]))
    if seed % 4 == 1:
        q = np.array([(x, y) for x in np.arange(0, 1.01, 0.25) for y in np.arange(0, 1.01, 0.125)])
    group = goal_groups(q)
    assert np.array_equal(group, _dense_groups(q))
    for k in (1, 2, 3):
        if k <= group.max():
            assert np.array_equal(kernel_scales(q, neighbors=k), _dense_scales(q, k)), k


@pytest.mark.parametrize("seed", range(8))
def test_fold_radii_are_those_of_the_fold(seed):
    """A fold's kernel radii, computed again only near the held-out goal, are those of its goals: for
    scattered goals, repeated throws, a grid, and a target that falls apart without its middle goal."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 80))
    q = rng.uniform(0, 1, (n, 1 + seed % 3))
    if seed % 3 == 0:
        q = np.repeat(q[: n // 3 + 1], 3, axis=0)[:n] + rng.normal(0, 0.007, (n, q.shape[1]))
    if seed % 4 == 1:
        q = np.array([(x, y) for x in np.arange(0, 1.01, 0.25) for y in np.arange(0, 1.01, 0.125)])
    if seed % 2 == 0:  # three goals 15 mm apart: one target, two without the middle one
        chain = np.full((3, q.shape[1]), 0.5)
        chain[:, 0] += [0.0, 0.015, 0.03]
        q = np.r_[q, chain]
    for k in (1, 3):
        scales = kernel_scales(q, neighbors=k)
        for i in range(len(q)):
            try:
                expect = kernel_scales(np.delete(q, i, axis=0), neighbors=k)
            except SynthesisError as exc:
                with pytest.raises(SynthesisError, match=re.escape(str(exc))):
                    kernel_scales_without(q, scales, k, i)
                continue
            assert np.array_equal(kernel_scales_without(q, scales, k, i), expect), (k, i)


def test_median_without_numpy_ma_is_numpys():
    from pipeline.core.regression import _median

    rng = np.random.default_rng(2)
    for n in (1, 2, 7, 10, 153):
        x = rng.random(n) * 10.0 ** rng.integers(-3, 3)
        assert _median(x) == float(np.median(x))
    assert np.isnan(_median(np.array([1.0, np.nan, 2.0]))) and np.isnan(_median(np.zeros(0)))
