"""The condensed subproblem (5) and the Riccati gains, against independent solvers."""

import numpy as np
import proxsuite
import pytest
from conftest import pendulum_swing_up
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator
from pydrake.systems.primitives import LinearSystem
from scipy.optimize import lsq_linear

import cofc_drake.solvers.proximal
from cofc_drake.controllers import lqr_gains
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.dynamics.linearization import Linearization, condense, linearize
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.condensed import (
    CondensingError,
    check_condensable,
    free_set_gains,
    free_set_gains_numpy,
    solve_condensed_box_qp,
    terminal_sensitivities,
    terminal_sensitivities_numpy,
)
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver


def random_model(rng, num_knots=12, n=4, m=2):
    a = np.eye(n) + 0.1 * rng.standard_normal((num_knots, n, n))
    b = rng.standard_normal((num_knots, n, m))
    return a, b


@pytest.mark.parametrize("implementation", [terminal_sensitivities, terminal_sensitivities_numpy],
                         ids=["compiled", "numpy"])
def test_sensitivities_are_the_linear_map_from_inputs_to_the_end(rng, implementation):
    a, b = random_model(rng)
    du = rng.standard_normal((len(b), b.shape[2]))
    dx = np.zeros(a.shape[1])
    for k in range(len(b)):
        dx = a[k] @ dx + b[k] @ du[k]
    s = implementation(a, b)
    np.testing.assert_allclose(np.einsum("kij,kj->i", s, du), dx, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("rank", [4, 2, 0])
@pytest.mark.parametrize("seed", range(4))
def test_condensed_box_qp_matches_a_dense_qp_solver(seed, rank, compiled):
    """Full-rank, rank-deficient (the case study's diag(kmin, 1, 0, 0)) and zero terminal
    Hessians, against proxsuite on the uncondensed dense QP; the Newton loop compiled and
    in numpy."""
    rng = np.random.default_rng(seed)
    a, b = random_model(rng)
    num_knots, n, m = b.shape
    s = terminal_sensitivities(a, b)
    d = rng.uniform(0.1, 2.0, (num_knots, m))
    q = rng.standard_normal((num_knots, m))
    lower, upper = -rng.uniform(0.0, 0.5, (num_knots, m)), rng.uniform(0.0, 0.5, (num_knots, m))
    phi_x = 10 * rng.standard_normal(n)
    root = rng.standard_normal((n, rank))
    if rank == n:
        phi_xx = root @ root.T + 10.0 ** rng.uniform(-1, 4) * np.eye(n)  # badly scaled on purpose
    else:
        phi_xx = 10.0 ** rng.uniform(-1, 2) * root @ root.T
    got = solve_condensed_box_qp(s, d, q, lower, upper, phi_x, phi_xx, compiled=compiled)
    assert got.multiplier.shape == (rank,)

    # the same QP, uncondensed into a dense Hessian, by proxsuite
    columns = np.transpose(s, (0, 2, 1)).reshape(num_knots * m, n)
    hessian = np.diag(d.ravel()) + columns @ phi_xx @ columns.T
    linear = q.ravel() + columns @ phi_x
    qp = proxsuite.proxqp.dense.QP(num_knots * m, 0, 0, True)
    qp.settings.eps_abs = 1e-12
    qp.settings.eps_rel = 0.0
    qp.init(hessian, linear, None, None, None, None, None, lower.ravel(), upper.ravel())
    qp.solve()
    assert qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    np.testing.assert_allclose(got.du.ravel(), qp.results.x, atol=1e-7)
    z = columns.T @ qp.results.x
    reference = linear @ qp.results.x + 0.5 * qp.results.x @ hessian @ qp.results.x
    assert got.predicted_change == pytest.approx(reference, rel=1e-8, abs=1e-10)
    np.testing.assert_allclose(got.terminal_step, z, atol=1e-6 * max(1, np.abs(z).max()))


def test_free_set_gains_are_the_lqr_of_the_free_inputs(rng):
    a, b = random_model(rng, num_knots=6, n=3, m=2)
    d = np.full((6, 2), 0.5)
    phi_xx = np.eye(3)
    free = np.ones((6, 2), dtype=bool)
    free[2, 1] = False
    gains = free_set_gains(a, b, d, phi_xx, free)
    assert np.all(gains[2, 1] == 0)
    # knot 5 (the last): the one-step LQR with value phi_xx
    quu = np.diag(d[5]) + b[5].T @ phi_xx @ b[5]
    np.testing.assert_allclose(gains[5], -np.linalg.solve(quu, b[5].T @ phi_xx @ a[5]), rtol=1e-12)


def joseph_form_gains(a, b, d, phi_xx, free, lxx, lux):
    """An independent reference: the free-input LQR with the value propagated in Joseph
    form, V <- l_xx + (A + B K)' V (A + B K) + K' D K + K' l_ux + l_ux' K."""
    num_knots, n, m = b.shape
    gains = np.zeros((num_knots, m, n))
    value = phi_xx
    for k in range(num_knots - 1, -1, -1):
        f = free[k]
        d_k = np.diag(d[k]) if d.ndim == 2 else d[k]
        if f.any():
            quu = (b[k].T @ value @ b[k] + d_k)[np.ix_(f, f)]
            gains[k, f] = -np.linalg.solve(quu, (lux[k] + b[k].T @ value @ a[k])[f])
        closed = a[k] + b[k] @ gains[k]
        value = (lxx[k] + closed.T @ value @ closed + gains[k].T @ d_k @ gains[k]
                 + gains[k].T @ lux[k] + lux[k].T @ gains[k])
    return gains


@pytest.mark.parametrize("implementation", [free_set_gains, free_set_gains_numpy], ids=["compiled", "numpy"])
@pytest.mark.parametrize("diagonal", [True, False])
@pytest.mark.parametrize("state_terms", [False, True])
def test_free_set_gains_match_a_joseph_form_reference(rng, diagonal, state_terms, implementation):
    num_knots, n, m = 40, 4, 3
    a, b = random_model(rng, num_knots=num_knots, n=n, m=m)
    d = rng.uniform(0.1, 2.0, (num_knots, m))
    if not diagonal:
        root = rng.normal(size=(num_knots, m, m))
        d = np.einsum("kij,klj->kil", root, root) + 0.1 * np.eye(m)
    free = rng.uniform(size=(num_knots, m)) < 0.7
    free[:5] = True
    free[5:8] = False
    root = rng.normal(size=(n, n))
    phi_xx = root @ root.T
    lxx = np.zeros((num_knots, n, n))
    lux = np.zeros((num_knots, m, n))
    if state_terms:
        lxx += 0.5 * np.eye(n)
        lux = 0.05 * rng.normal(size=(num_knots, m, n))
    got = implementation(a, b, d, phi_xx, free, **({"lxx": lxx, "lux": lux} if state_terms else {}))
    want = joseph_form_gains(a, b, d, phi_xx, free, lxx, lux)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-11 * np.abs(want).max())
    assert np.all(got[~free] == 0.0)


@pytest.mark.parametrize("diagonal", [True, False])
def test_free_set_gains_of_a_semi_implicit_euler_map_match_the_joseph_form_reference(rng, diagonal):
    """The recursion that reads only the rows of v+ (x = [q; v], the rows of q+ built from them
    as the compiled map builds them) against the dense reference; with running state terms
    the dense recursion runs instead, and is right too."""
    num_knots, nq, m, h = 30, 3, 2, 0.05
    n = 2 * nq
    a_low = np.hstack([np.zeros((nq, nq)), np.eye(nq)]) + 0.3 * rng.standard_normal((num_knots, nq, n))
    b_low = rng.standard_normal((num_knots, nq, m))
    a = np.concatenate([h * a_low + np.eye(n)[:nq], a_low], axis=1)
    b = np.concatenate([h * b_low, b_low], axis=1)
    d = rng.uniform(0.1, 2.0, (num_knots, m))
    if not diagonal:
        root = rng.normal(size=(num_knots, m, m))
        d = np.einsum("kij,klj->kil", root, root) + 0.1 * np.eye(m)
    free = rng.uniform(size=(num_knots, m)) < 0.7
    free[:4], free[4:6] = True, False
    root = rng.normal(size=(n, n))
    phi_xx = root @ root.T
    got = free_set_gains(a, b, d, phi_xx, free, semi_implicit_step=h)
    want = joseph_form_gains(a, b, d, phi_xx, free, np.zeros((num_knots, n, n)), np.zeros((num_knots, m, n)))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-11 * np.abs(want).max())
    assert np.all(got[~free] == 0.0)
    lxx, lux = np.tile(0.5 * np.eye(n), (num_knots, 1, 1)), 0.05 * rng.normal(size=(num_knots, m, n))
    got = free_set_gains(a, b, d, phi_xx, free, lxx=lxx, lux=lux, semi_implicit_step=h)
    np.testing.assert_allclose(got, joseph_form_gains(a, b, d, phi_xx, free, lxx, lux), rtol=1e-9,
                               atol=1e-11 * np.abs(want).max())


def test_the_linearisation_of_a_semi_implicit_euler_map_says_so(monkeypatch):
    """`linearize` marks the map whose rows of q+ the structured recursion rebuilds (they are
    h times the rows of v+ plus q, exactly), an RK4 map not; the pendulum's solve is the same
    with the structured recursion as with the dense one."""
    rng = np.random.default_rng(1)
    rk4 = double_integrator_problem()
    u = rng.uniform(-1, 1, (rk4.num_knots, 1))
    assert linearize(rk4, rk4.dynamics.rollout(rk4.x0, u), u).semi_implicit_step is None
    pendulum = pendulum_swing_up(integrator="semi_implicit_euler")
    u = rng.uniform(-1, 1, (pendulum.num_knots, 1))
    model = linearize(pendulum, pendulum.dynamics.rollout(pendulum.x0, u), u)
    h = model.semi_implicit_step
    assert h == pendulum.time_step
    np.testing.assert_array_equal(model.a[:, :1], h * model.a[:, 1:] + np.eye(2)[:1])
    np.testing.assert_array_equal(model.b[:, :1], h * model.b[:, 1:])
    structured = SuccessiveApproximationSolver(pendulum).solve(0.0)
    dense = cofc_drake.solvers.proximal.free_set_gains
    monkeypatch.setattr(cofc_drake.solvers.proximal, "free_set_gains",
                        lambda *args, semi_implicit_step=None, **kwargs: dense(*args, **kwargs))
    reference = SuccessiveApproximationSolver(pendulum).solve(0.0)
    assert structured.iterations == reference.iterations
    assert structured.cost == pytest.approx(reference.cost, rel=1e-12)
    np.testing.assert_allclose(structured.u, reference.u, atol=1e-9)


def test_structure_checks_name_what_is_wrong():
    z = np.zeros((3, 2, 2))
    with pytest.raises(CondensingError, match="state terms"):
        check_condensable(np.ones((3, 2)), z, z, np.tile(np.eye(2), (3, 1, 1)), np.eye(2))
    with pytest.raises(CondensingError, match="diagonal"):
        check_condensable(np.zeros((3, 2)), z, z, np.ones((3, 2, 2)), np.eye(2))
    with pytest.raises(CondensingError, match="non-negative input weight, got a smallest diagonal of -1"):
        check_condensable(np.zeros((3, 2)), z, z, -np.tile(np.eye(2), (3, 1, 1)), np.eye(2))
    with pytest.raises(CondensingError, match="semi-definite, got an eigenvalue of -2"):
        check_condensable(np.zeros((3, 2)), z, z, np.tile(np.eye(2), (3, 1, 1)), np.diag([1.0, -2.0]))
    # no input weight and a singular terminal Hessian: the case study's structure
    check_condensable(np.zeros((3, 2)), z, z, np.zeros((3, 2, 2)), np.diag([1.0, 0.0]))


def double_integrator_problem(*, horizon=2.0, terminal_weight=None, state_weight=None, bound=1e3):
    h = 0.05
    system = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          np.eye(2), np.zeros((2, 1)))
    return OptimalControlProblem(
        system, x0=[1.0, 0.0], horizon=horizon, time_step=h, u_min=[-bound], u_max=[bound],
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 10.0]) if terminal_weight is None
                                            else terminal_weight),
        running_cost=QuadraticRunningCost(num_states=2, num_inputs=1, state_weight=state_weight,
                                          input_weight=[[1.0]]))


def test_lqr_gains_equal_drakes_dare_gain_when_the_end_weight_is_its_solution():
    problem = double_integrator_problem(state_weight=np.eye(2))
    solver = SuccessiveApproximationSolver(problem)
    solution = solver.solution_from_inputs(np.zeros((problem.num_knots, 1)))
    a, b = problem.dynamics.jacobians(solution.x, solution.u, t0=0.0)
    h = problem.time_step
    k_dare, s_dare = DiscreteTimeLinearQuadraticRegulator(a[0], b[0], h * np.eye(2), h * np.eye(1))
    problem = double_integrator_problem(state_weight=np.eye(2), terminal_weight=s_dare)
    solver = SuccessiveApproximationSolver(problem)
    gains = lqr_gains(problem, solver.solution_from_inputs(np.zeros((problem.num_knots, 1))))
    for k in (0, problem.num_knots // 2, problem.num_knots - 1):
        np.testing.assert_allclose(gains[k], -k_dare, rtol=1e-8)


def test_condensed_solver_reaches_the_unconstrained_optimum_of_a_linear_problem():
    """Linear dynamics, cost in u and x_N only: the optimum is one linear solve away."""
    problem = double_integrator_problem()
    solution = SuccessiveApproximationSolver(
        problem, options=SolverOptions(coarsening=1, max_iterations=20,
                                       initial_regularization=0.0, min_regularization=0.0)).solve(0.0)
    a, b = problem.dynamics.jacobians(solution.x, solution.u, t0=0.0)
    s = terminal_sensitivities(a, b)
    columns = s[:, :, 0].T  # (n, N)
    h = problem.time_step
    free_end = np.linalg.matrix_power(a[0], problem.num_knots) @ problem.x0
    weight = problem.terminal_cost.weight
    # stationarity of h/2 |u|^2 + 1/2 |free_end + S u|^2_W
    u_star = np.linalg.solve(h * np.eye(problem.num_knots) + columns.T @ weight @ columns,
                             -columns.T @ weight @ free_end)
    np.testing.assert_allclose(solution.u[:, 0], u_star, rtol=1e-7, atol=1e-9)
    assert solution.iterations <= 3


@pytest.mark.parametrize("dense_limit", [2000, 0])
def test_proximal_solver_with_a_running_state_cost_matches_bounded_least_squares(dense_limit,
                                                                                 monkeypatch):
    """A running state cost takes the dense (N m <= DENSE_LIMIT) or the sparse QP branch of
    the proximal subproblem; on a linear problem the optimum is a bounded least-squares
    problem in u (scipy's BVLS)."""
    monkeypatch.setattr(cofc_drake.solvers.proximal, "DENSE_LIMIT", dense_limit)
    problem = double_integrator_problem(state_weight=np.diag([4.0, 1.0]), bound=2.0)
    solution = SuccessiveApproximationSolver(
        problem, options=SolverOptions(coarsening=1, max_iterations=30, relative_tolerance=1e-14,
                                       input_tolerance=1e-11)).solve(0.0)
    h, num_knots = problem.time_step, problem.num_knots
    a, b = problem.dynamics.jacobians(solution.x, solution.u, t0=0.0)
    # x_k = a^k x0 + sum_{j<k} a^(k-1-j) b u_j, stacked for k = 1..N
    transition = np.zeros((num_knots * 2, num_knots))
    free = np.zeros(num_knots * 2)
    for k in range(1, num_knots + 1):
        free[2 * (k - 1):2 * k] = np.linalg.matrix_power(a[0], k) @ problem.x0
        for j in range(k):
            transition[2 * (k - 1):2 * k, j] = (np.linalg.matrix_power(a[0], k - 1 - j) @ b[0])[:, 0]
    wx = np.sqrt(h) * np.sqrt(np.diag([4.0, 1.0]))
    wn = np.sqrt(problem.terminal_cost.weight)
    rows_a, rows_b = [], []
    for k in range(1, num_knots):  # running state cost on x_1..x_{N-1} (x_0 is fixed)
        rows_a.append(wx @ transition[2 * (k - 1):2 * k])
        rows_b.append(-wx @ free[2 * (k - 1):2 * k])
    rows_a.append(wn @ transition[-2:])
    rows_b.append(-wn @ free[-2:])
    rows_a.append(np.sqrt(h) * np.eye(num_knots))
    rows_b.append(np.zeros(num_knots))
    fit = lsq_linear(np.vstack(rows_a), np.concatenate(rows_b), bounds=(-2.0, 2.0), method="bvls",
                     tol=1e-14)
    constant = 0.5 * h * problem.x0 @ np.diag([4.0, 1.0]) @ problem.x0  # x_0's running cost
    assert np.any(np.isclose(np.abs(fit.x), 2.0))  # a bound is active
    assert solution.cost == pytest.approx(fit.cost + constant, rel=1e-9)
    np.testing.assert_allclose(solution.u[:, 0], fit.x, atol=1e-5)


def test_the_dense_condensing_is_the_subproblem_rolled_out(rng):
    """H, g0, F of `condense` against the subproblem (5) evaluated by rolling the linear
    model out: J(dU, dx_0) - J(0, dx_0) = 1/2 dU' H dU + (g0 + F dx_0)' dU for random
    dU and dx_0 (a quadratic in dU matches at that many points only with its own H, g0, F)."""
    num, n, m = 9, 3, 2
    a, b = random_model(rng, num, n, m)
    lx, lu = rng.normal(size=(num, n)), rng.normal(size=(num, m))
    q = rng.normal(size=(num, n, n))
    lux = rng.normal(size=(num, m, n))
    w = rng.normal(size=(num, m, m))
    terminal = rng.normal(size=(n, n))
    model = Linearization(a, b, lx, lu, q @ np.swapaxes(q, 1, 2), lux, w @ np.swapaxes(w, 1, 2) + np.eye(m),
                          rng.normal(size=n), terminal @ terminal.T)

    def objective(du, dx0):
        dx, total = dx0, 0.0
        for k in range(num):
            total += (model.lx[k] @ dx + model.lu[k] @ du[k] + 0.5 * dx @ model.lxx[k] @ dx
                      + du[k] @ model.lux[k] @ dx + 0.5 * du[k] @ model.luu[k] @ du[k])
            dx = a[k] @ dx + b[k] @ du[k]
        return total + model.phi_x @ dx + 0.5 * dx @ model.phi_xx @ dx

    hessian, gradient, state_gain = condense(model)
    np.testing.assert_array_equal(hessian, hessian.T)
    for _ in range(20):
        du, dx0 = rng.normal(size=(num, m)), rng.normal(size=n)
        flat = du.ravel()
        predicted = 0.5 * flat @ hessian @ flat + (gradient + state_gain @ dx0) @ flat
        assert objective(du, dx0) - objective(np.zeros((num, m)), dx0) == pytest.approx(predicted, rel=1e-10)
    floored, _, _ = condense(model, floor=0.5)
    np.testing.assert_allclose(floored - hessian, 0.5 * np.eye(num * m), atol=1e-14)
