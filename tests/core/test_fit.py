import numpy as np
import pytest

from pipeline.core import bspline
from pipeline.core.fit import (
    SampleSet,
    evaluate_samples,
    normal_bands,
    normal_bands_after_insertion,
    normal_equations,
    solve_examples,
)


def test_normal_equations_match_dense_least_squares():
    rng = np.random.default_rng(0)
    knots = bspline.clamped_knots([0.2, 0.5, 0.7])
    times = [np.sort(rng.random(80)) * 1.3, np.sort(rng.random(60)) * 0.9]
    times = [np.r_[0, t] for t in times]
    T = np.array([1.3, 0.9])
    pos = [rng.normal(size=(len(t), 3)) for t in times]
    vel = [rng.normal(size=(len(t), 3)) for t in times]
    smp = SampleSet.from_examples(times, T, pos, vel)
    g, r = normal_equations(smp, knots, velocity_weight=0.3)
    c = solve_examples(g, r)
    for i in range(2):
        s = times[i] / T[i]
        a = np.vstack(
            [bspline.design_matrix(s, knots).toarray(), np.sqrt(0.3) * bspline.design_matrix(s, knots, nu=1).toarray()]
        )
        y = np.vstack([pos[i], np.sqrt(0.3) * vel[i] * T[i]])
        ref = np.linalg.lstsq(a, y, rcond=None)[0]
        # normal equations square the condition number: their solve is within n eps cond(a)^2 of it
        tol = 2 * a.shape[1] * np.finfo(float).eps * np.linalg.cond(a) ** 2 * np.linalg.norm(ref)
        assert tol < 1e-6 * np.linalg.norm(ref) and np.linalg.norm(c[i] - ref) <= tol
    assert evaluate_samples(smp, knots, c).shape == (smp.s.size, 3)


def test_shape_errors():
    with pytest.raises(ValueError, match="velocity shape"):
        SampleSet(np.zeros(3, int), np.zeros(3), np.zeros((3, 2)), np.zeros((3, 3)), 1)
    smp = SampleSet(np.zeros(3, int), np.array([0, 0.5, 1.0]), np.zeros((3, 2)), None, 1)
    with pytest.raises(ValueError, match="a velocity weight was given but the samples carry no velocities"):
        normal_equations(smp, bspline.clamped_knots(), velocity_weight=1.0)


@pytest.mark.parametrize(("velocity_weight", "interleaved"), [(0.0, True), (0.3, True), (0.3, False)])
def test_normal_bands_after_a_knot_insertion_equal_a_fresh_assembly_bit_for_bit(velocity_weight, interleaved):
    """The knot search's incremental Gram bands: only the columns near the new knot summed again, the
    others copied or shifted, equal to assembling every sample on the new knots (examples interleaved, or
    each one increasing run whose samples near the knot are found by bisection; an insertion next to
    each end, a knot that is already there)."""
    rng = np.random.default_rng(9)
    n_ex = 5
    times = [np.sort(rng.random(400 + 37 * i)) for i in range(n_ex)]
    durations = np.ones(n_ex)
    pos = [rng.normal(size=(t.size, 3)) for t in times]
    samples = SampleSet.from_examples(times, durations, pos, [rng.normal(size=(t.size, 3)) for t in times])
    if interleaved:  # the kernels make each example's samples one run, not in time order
        shuffled = rng.permutation(samples.s.size)
        samples = SampleSet(samples.example[shuffled], samples.s[shuffled], samples.position[shuffled],
                            samples.velocity[shuffled], n_ex)  # fmt: skip
    assert samples.runs[2] is not interleaved
    interior = sorted(rng.random(15))
    for new in [*rng.random(5), 2e-3, 0.998, interior[7]]:
        old_knots = bspline.clamped_knots(interior)
        new_knots = bspline.clamped_knots(sorted([*interior, new]))
        old = normal_bands(samples, old_knots, velocity_weight)
        rows = bspline.rows_at(samples.s, new_knots)
        got = normal_bands_after_insertion(samples, new_knots, new, old, velocity_weight, rows=rows)
        want = normal_bands(samples, new_knots, velocity_weight, rows=rows)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        interior = sorted({*interior, new})


def test_evaluate_rows_equals_each_owners_spline_and_checks_its_indices():
    """Every sample's row of its own example's spline (values and derivatives) against the dense design
    matrix times that example's coefficients: each is a sum of degree + 1 products, within (degree + 1)
    eps of the sum of their magnitudes; rows or owners outside the coefficients are refused."""
    from pipeline.core.bspline import SplineError
    from pipeline.core.fit import evaluate_rows

    rng = np.random.default_rng(4)
    knots = bspline.clamped_knots(np.sort(rng.random(7)))
    nb = bspline.n_basis(knots)
    coef = rng.normal(size=(3, nb, 2))
    s = rng.random(500)
    owner = rng.integers(0, 3, size=s.size)
    first, val, der = bspline.rows_at(s, knots)
    for nu, basis in ((0, val), (1, der)):
        dense = bspline.design_matrix(s, knots, nu=nu).toarray()  # (n, N)
        ref = np.einsum("nk,nkd->nd", dense, coef[owner])
        bound = (val.shape[1] + 1) * np.finfo(float).eps * np.einsum("nk,nkd->nd", np.abs(dense), np.abs(coef[owner]))
        got = evaluate_rows(first, basis, coef, owner)
        assert got.shape == (s.size, 2) and np.all(np.abs(got - ref) <= bound)
    with pytest.raises(SplineError, match="outside the coefficients"):
        evaluate_rows(first, val, coef, np.where(owner == 2, 3, owner))
    with pytest.raises(SplineError, match="outside the coefficients"):
        evaluate_rows(first, val, coef[:, :-1], owner)
    for rows, basis, owners in ((first, val, owner[:-1]), (first, val[:, 0], owner), (first[:, None], val, owner)):
        with pytest.raises(SplineError, match="must describe the same samples"):
            evaluate_rows(rows, basis, coef, owners)


def _wide_samples(dim: int, seed: int = 4) -> tuple[SampleSet, np.ndarray]:
    rng = np.random.default_rng(seed)
    times = [np.r_[0.0, np.sort(rng.random(n)), 1.0] for n in (90, 130, 70)]
    pos = [rng.normal(size=(len(t), dim)) for t in times]
    vel = [rng.normal(size=(len(t), dim)) for t in times]
    knots = bspline.clamped_knots(np.sort(rng.uniform(0.05, 0.95, 9)))
    return SampleSet.from_examples(times, np.ones(3), pos, vel), knots


@pytest.mark.parametrize("dim", [3, 2])
def test_the_usual_widths_build_gives_the_generic_loops_bits(dim):
    """At degree 5 with three coordinates the Gram and error kernels run builds whose loop lengths are
    constants (the errors with the coordinates as vector lanes): bit for bit what the generic loop gives,
    here called with the widths as run-time values; with two coordinates both are the generic loop."""
    from pipeline.core import jit
    from pipeline.core.fit import _by_example, _errors_of, _gram_rhs_of, sample_errors

    jit.use_jit()
    smp, knots = _wide_samples(dim)
    band, rhs = normal_bands(smp, knots, 0.3)
    first, val, der, starts, pos, vel, w = _by_example(smp, knots, 0.3, bspline.DEGREE, None)
    ref_band, ref_rhs = np.zeros_like(band), np.zeros_like(rhs)
    for e in range(smp.n_examples):
        _gram_rhs_of(first, val, der, starts[e], starts[e + 1], pos, vel, w, ref_band[e], ref_rhs[e], 0,
                     band.shape[1] - 1, val.shape[1], dim)  # fmt: skip
    np.testing.assert_array_equal(band, ref_band, strict=True)
    np.testing.assert_array_equal(rhs, ref_rhs, strict=True)
    coef = solve_examples(normal_equations(smp, knots, 0.3)[0], rhs)
    err = sample_errors(smp, knots, coef, 0.3)
    ref = np.empty(smp.s.size)
    _errors_of(first, val, der, np.ascontiguousarray(smp.example), np.ascontiguousarray(coef), pos, vel, w, ref, 0,
               ref.size, val.shape[1], dim)  # fmt: skip
    np.testing.assert_array_equal(err, ref, strict=True)


@pytest.mark.parametrize("interleaved", [False, True])
def test_samples_without_an_example_are_the_others_in_their_order(interleaved):
    smp, _ = _wide_samples(3)
    if interleaved:  # the examples' samples not one run each: what a mask keeps
        order = np.random.default_rng(1).permutation(smp.s.size)
        smp = SampleSet(smp.example[order], smp.s[order], smp.position[order], smp.velocity[order], smp.n_examples)
    for e in range(smp.n_examples):
        out, keep = smp.without(e), smp.example != e
        np.testing.assert_array_equal(out.example, smp.example[keep] - (smp.example[keep] > e), strict=True)
        for a, b in ((out.s, smp.s), (out.position, smp.position), (out.velocity, smp.velocity)):
            np.testing.assert_array_equal(a, b[keep], strict=True)
        assert out.n_examples == smp.n_examples - 1
