"""The box QP component against an exact active-set enumeration."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cofc_drake.kernels.qp import box_qp, box_qp_after, box_qp_from
from cofc_drake.qp.box_qp import (
    BoxQP,
    QPStatus,
    raise_smallest_eigenvalue,
    solve_box_qp_active_set,
    solve_box_qp_by_enumeration,
    solve_box_qp_pdas,
    solve_box_qp_primal,
)


def random_qp(rng, m):
    a = rng.normal(size=(m, m))
    h = a @ a.T + 0.1 * np.eye(m)
    g = rng.normal(scale=3.0, size=m)
    lower = -rng.uniform(0.1, 1.0, m)
    upper = rng.uniform(0.1, 1.0, m)
    return h, g, lower, upper


@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_proxsuite_box_qp_matches_enumeration(rng, m):
    dut = BoxQP(m)
    active_seen = 0
    for _ in range(30):  # warm-started re-solves of different QPs on one instance
        h, g, lower, upper = random_qp(rng, m)
        result = dut.solve(h, g, lower, upper)
        exact = solve_box_qp_by_enumeration(h, g, lower, upper)
        assert result.status == QPStatus.SOLVED
        np.testing.assert_allclose(result.x, exact, atol=1e-8)
        at_bound = np.isclose(exact, lower) | np.isclose(exact, upper)
        active_seen += int(at_bound.sum())
        # Active bounds are met exactly (polished), not approached from inside.
        np.testing.assert_array_equal(result.x[np.isclose(exact, lower)], lower[np.isclose(exact, lower)])
        np.testing.assert_array_equal(result.x[np.isclose(exact, upper)], upper[np.isclose(exact, upper)])
    assert active_seen > 0


@given(h=st.floats(1e-3, 1e3), g=st.floats(-1e3, 1e3), lo=st.floats(-5, 0),
       width=st.one_of(st.just(0.0), st.floats(1e-3, 5)))
@settings(max_examples=100, deadline=None)
def test_closed_form_agrees_with_proxsuite_for_one_variable(h, g, lo, width):
    """Well-scaled QPs (curvature and box width >= 1e-3): both answers are exact there."""
    lower, upper = np.array([lo]), np.array([lo + width])
    closed = BoxQP(1).solve(np.array([[h]]), np.array([g]), lower, upper)
    exact = solve_box_qp_by_enumeration(np.array([[h]]), np.array([g]), lower, upper)
    np.testing.assert_allclose(closed.x, exact, rtol=1e-12, atol=1e-12)
    prox = BoxQP(1, closed_form=False).solve(np.array([[h]]), np.array([g]), lower, upper)
    np.testing.assert_allclose(prox.x, exact, rtol=1e-9, atol=1e-9)


def test_raise_smallest_eigenvalue():
    h = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues -1, 3
    raised = raise_smallest_eigenvalue(h, 0.5)
    np.testing.assert_allclose(np.linalg.eigvalsh(raised), [0.5, 4.5])
    pd = np.array([[2.0, 0.0], [0.0, 3.0]])
    np.testing.assert_array_equal(raise_smallest_eigenvalue(pd, 0.5), pd)
    stack = raise_smallest_eigenvalue(np.stack([h, pd]), 1.0)
    assert np.linalg.eigvalsh(stack)[:, 0].min() == pytest.approx(1.0)


def test_bad_size_is_named():
    with pytest.raises(ValueError, match="num_variables=0"):
        BoxQP(0)


@pytest.mark.parametrize("method", ["python", "compiled"])
@pytest.mark.parametrize("condition", [1e2, 1e6, 1e9])
def test_active_set_matches_enumeration_on_badly_conditioned_qps(rng, condition, method):
    """The UR10 cQP Hessians reach condition numbers near 1e8; start sets are random. The
    primal method in Python (the reference) and in machine code (what `BoxQP` runs)."""
    solve = {"python": solve_box_qp_active_set, "compiled": solve_box_qp_primal}[method]
    m = 6
    for _ in range(40):
        basis, _ = np.linalg.qr(rng.normal(size=(m, m)))
        h = basis @ np.diag(np.geomspace(1.0, condition, m)) @ basis.T
        g = rng.normal(scale=condition ** 0.5, size=m)
        lower, upper = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
        working = rng.integers(-1, 2, m)
        x, state, _ = solve(h, g, lower, upper, working)
        exact = solve_box_qp_by_enumeration(h, g, lower, upper)
        np.testing.assert_allclose(x, exact, atol=1e-9 * (1 + np.abs(exact).max()))
        np.testing.assert_array_equal(x[state == -1], lower[state == -1])
        np.testing.assert_array_equal(x[state == 1], upper[state == 1])


def test_large_qps_still_go_to_proxsuite(rng):
    dut = BoxQP(14)
    h, g, lower, upper = random_qp(rng, 14)
    result = dut.solve(h, g, lower, upper)
    assert result.status == QPStatus.SOLVED and result.iterations > 0
    grad = h @ result.x + g
    free = (result.x > lower + 1e-9) & (result.x < upper - 1e-9)
    np.testing.assert_allclose(grad[free], 0.0, atol=1e-7)


@pytest.mark.parametrize("condition", [1e2, 1e8])
def test_primal_dual_active_set_is_exact_or_declines(rng, condition):
    m, answered = 6, 0
    for _ in range(60):
        basis, _ = np.linalg.qr(rng.normal(size=(m, m)))
        h = basis @ np.diag(np.geomspace(1.0, condition, m)) @ basis.T
        g = rng.normal(scale=condition ** 0.5, size=m)
        lower, upper = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
        result = solve_box_qp_pdas(h, g, lower, upper, rng.integers(-1, 2, m))
        if result is None:
            continue  # declined: BoxQP falls back to the primal method
        answered += 1
        exact = solve_box_qp_by_enumeration(h, g, lower, upper)
        np.testing.assert_allclose(result[0], exact, atol=1e-9 * (1 + np.abs(exact).max()))
    # well-conditioned: it answers nearly all (measured 58 of 60); at 1e8 few (5 of 60)
    assert answered >= (45 if condition < 1e4 else 1)


def _random_box_qp(rng, m, *, condition, scale):
    """(H, g, lower, upper, the unconstrained minimiser) of a random box QP: H of that
    condition number in a random basis, g of that scale, bounds within 0.1-1 of zero."""
    basis, _ = np.linalg.qr(rng.normal(size=(m, m)))
    h = basis @ np.diag(np.geomspace(1.0, condition, m)) @ basis.T
    g = rng.normal(scale=scale, size=m)
    lower, upper = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
    return h, g, lower, upper, -np.linalg.solve(h, g)


def test_the_compiled_forward_passs_qp_answers_what_the_primal_dual_method_declines(rng):
    """`cofc_drake.kernels.qp.box_qp` (the compiled forward pass's QP): where PDAS cycles, the
    compiled primal method finishes, so the forward pass never leaves for Python; its
    answers equal the enumeration's. Before, each decline sent CII's whole UR10
    preparation back to Python (0.24 -> 0.85 ms, and 8.5 ms once to load a signature)."""
    m, declined = 6, 0
    for _ in range(60):
        h, g, lower, upper, unconstrained = _random_box_qp(rng, m, condition=1e8, scale=1e4)
        start = np.where(unconstrained < lower, -1, np.where(unconstrained > upper, 1, 0)).astype(np.int64)
        declined += box_qp_from(h, g, lower, upper, start, np.empty(m)) == 0
        x = unconstrained.copy()
        assert box_qp(h, g, lower, upper, x)
        exact = solve_box_qp_by_enumeration(h, g, lower, upper)
        np.testing.assert_allclose(x, exact, atol=1e-9 * (1 + np.abs(exact).max()))
    assert declined >= 5  # the primal method was needed (measured: 30 of 60)


def test_a_box_qp_started_from_a_neighbours_working_set_gives_the_same_solution(rng):
    """`box_qp_after` (the compiled forward pass's QP, started from the previous knot's
    working set): from the solution's own working set, from a wrong one and from none, the
    minimiser of the enumeration, bit for bit `box_qp`'s; `state` leaves as the
    solution's working set."""
    m = 6
    for trial in range(40):
        h, g, lower, upper, unconstrained = _random_box_qp(rng, m, condition=1e4, scale=30.0)
        cold = unconstrained.copy()
        assert box_qp(h, g, lower, upper, cold)
        exact = solve_box_qp_by_enumeration(h, g, lower, upper)
        np.testing.assert_allclose(cold, exact, atol=1e-9 * (1 + np.abs(exact).max()))
        own = np.where(cold <= lower, -1, np.where(cold >= upper, 1, 0)).astype(np.int64)
        wrong = rng.integers(-1, 2, size=m).astype(np.int64)
        for start, warm in ((own, True), (wrong, True), (np.zeros(m, dtype=np.int64), False)):
            state, x = start.copy(), unconstrained.copy()
            assert box_qp_after(h, g, lower, upper, x, state, warm), trial
            np.testing.assert_allclose(x, exact, atol=1e-9 * (1 + np.abs(exact).max()))
            active = np.where(x <= lower, -1, np.where(x >= upper, 1, 0))
            assert np.all(state[state != 0] == active[state != 0])
        state, x = own.copy(), unconstrained.copy()
        box_qp_after(h, g, lower, upper, x, state, True)
        np.testing.assert_array_equal(x, cold)  # the same active set: the same last solve


def test_a_failed_solve_does_not_warm_start_the_next(rng):
    """After a QP that fails (a linear term of 1e299, as an extreme measured state gives
    RTI-MPC), the next, ordinary QP is solved at the first attempt, as by a fresh solver
    (before: the failed solve's duals warm-started it, it ran to its iteration cap and was
    repeated from scratch; measured 7 s instead of 3 ms in the joint's RTI)."""
    m = 30
    root = rng.normal(size=(m, m))
    hessian = root @ root.T + np.eye(m)
    lower, upper = -np.ones(m), np.ones(m)
    dut = BoxQP(m, active_set_limit=0, max_iterations=30)
    extreme = 1e299 * rng.normal(size=m)
    extreme[0] = 0.0  # not the dominated vertex, so proxsuite gets it
    assert dut.solve(hessian, extreme, lower, upper).status != QPStatus.SOLVED
    gradient = rng.normal(size=m)
    after = dut.solve(hessian, gradient, lower, upper, initial_guess=np.zeros(m))
    fresh = BoxQP(m, active_set_limit=0, max_iterations=30).solve(hessian, gradient, lower, upper,
                                                                  initial_guess=np.zeros(m))
    assert after.status == fresh.status == QPStatus.SOLVED
    assert not after.retried and not fresh.retried
    np.testing.assert_allclose(after.x, fresh.x, atol=1e-9)


def test_non_finite_data_fail_at_once():
    result = BoxQP(3).solve(np.eye(3), np.array([0.0, np.inf, 1.0]), -np.ones(3), np.ones(3))
    assert result.status == QPStatus.FAILED and result.iterations == 0
    assert np.all(np.isfinite(result.x))


def test_a_dominating_gradient_gives_its_vertex_at_once(rng):
    """|g| far above |H| x the box: the solution is the vertex against g's signs, exactly
    (proxsuite needed 205 s for 50 variables at |g| ~ 1e30)."""
    m = 6
    root = rng.normal(size=(m, m))
    hessian = root @ root.T + np.eye(m)
    gradient = 1e30 * rng.normal(size=m)
    result = BoxQP(m, active_set_limit=0).solve(hessian, gradient, -np.ones(m), np.ones(m))
    assert result.status == QPStatus.SOLVED and result.iterations == 0
    expected = solve_box_qp_by_enumeration(hessian, gradient, -np.ones(m), np.ones(m))
    np.testing.assert_array_equal(result.x, expected)
