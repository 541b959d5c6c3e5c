"""State bounds in the problem: validated like the input bounds, read from a MultibodyPlant,
kept by our default solve (checked against SNOPT on the same discrete problem from several
starts) and by the SNOPT transcription, reported by the sweep."""

import warnings
import xml.etree.ElementTree as ElementTree

import numpy as np
import proxsuite
import pytest
from conftest import PENDULUM_VELOCITY_LIMIT as VELOCITY_LIMIT
from conftest import pendulum_swing_up as pendulum

from cofc_drake import (
    SolverOptions,
    SuccessiveApproximationSolver,
    make_ur10_plant,
    solve_by_transcription,
    state_bounds_of,
    ur10_urdf_path,
)
from cofc_drake.dynamics.linearization import Linearization
from cofc_drake.plants.multi_input import make_two_link_arm_problem
from cofc_drake.plants.planar_arm import make_planar_arm_problem
from cofc_drake.solvers.starts import SolveWarning
from cofc_drake.solvers.subproblem import solve_bounded_lq_subproblem


def test_free_entries_are_infinite_and_an_unbounded_problem_keeps_its_fingerprint():
    free = pendulum()
    assert np.all(free.x_min == -np.inf) and np.all(free.x_max == np.inf) and not free.has_state_bounds
    same = pendulum(x_min=[np.nan, -np.inf], x_max=[np.inf, np.nan])
    assert not same.has_state_bounds and same.fingerprint() == free.fingerprint()
    bounded = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[None, VELOCITY_LIMIT])
    assert bounded.x_min.tolist() == [-np.inf, -VELOCITY_LIMIT] and bounded.x_max[0] == np.inf
    assert bounded.fingerprint() != free.fingerprint()
    for derived in (bounded.with_time_step(0.1), bounded.tail(10, np.zeros(2))):
        assert derived.x_min.tolist() == bounded.x_min.tolist()
        assert derived.x_max.tolist() == bounded.x_max.tolist()


@pytest.mark.parametrize(("bounds", "message"), [
    ({"x_min": [0.0]}, r"x_min must have shape \(2,\), got shape \(1,\)"),
    ({"x_max": [[1.0, 2.0]]}, r"x_max must have shape \(2,\), got shape \(1, 2\)"),
    ({"x_min": ["low", 0.0]}, "x_min must be numeric, got x_min=\\['low', 0.0\\]"),
    ({"x_min": [np.inf, 0.0]}, r"x_min must not be inf .* at index \[0\]"),
    ({"x_max": [0.0, -np.inf]}, r"x_max must not be -inf .* at index \[1\]"),
    ({"x_min": [0.0, 2.0], "x_max": [1.0, 1.0]}, r"x_min must not exceed x_max, .* at index \[1\]"),
])
def test_bad_state_bounds_are_refused_naming_the_value(bounds, message):
    with pytest.raises(ValueError, match=message):
        pendulum(**bounds)


def test_a_multibody_plants_bounds_are_its_urdfs_joint_limits():
    limits = [joint.find("limit") for joint in ElementTree.parse(ur10_urdf_path()).getroot().iter("joint")
              if joint.get("type") == "revolute"]
    lower = np.array([float(limit.get("lower")) for limit in limits])
    upper = np.array([float(limit.get("upper")) for limit in limits])
    velocity = np.array([float(limit.get("velocity")) for limit in limits])
    x_min, x_max = state_bounds_of(make_ur10_plant())
    np.testing.assert_allclose(x_min, np.concatenate([lower, -velocity]))
    np.testing.assert_allclose(x_max, np.concatenate([upper, velocity]))
    inner_min, inner_max = state_bounds_of(make_ur10_plant(), margin=0.1)
    np.testing.assert_allclose(inner_max - inner_min, 0.8 * (x_max - x_min))
    with pytest.raises(ValueError, match=r"margin must be in \[0, 0.5\), got margin=0.5"):
        state_bounds_of(make_ur10_plant(), margin=0.5)


def test_our_default_solve_keeps_the_bounds_and_reaches_snopts_best_from_several_starts():
    free = pendulum()
    unbounded = SuccessiveApproximationSolver(free).solve()
    assert np.abs(unbounded.x[:, 1]).max() > VELOCITY_LIMIT + 0.5  # the bound matters here
    problem = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[np.nan, VELOCITY_LIMIT])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ours = SuccessiveApproximationSolver(problem).solve()
    assert not [w for w in caught if "state bounds" in str(w.message)]  # within them
    assert ours.status == "converged"
    assert np.abs(ours.x[1:, 1]).max() <= VELOCITY_LIMIT * (1 + 1e-6)
    report = ours.diagnostics["state_bounds"]
    assert report["enforced"] and report["within_tolerance"] and report["feasible"]
    excess = max(np.abs(ours.x[1:, 1]).max() - VELOCITY_LIMIT, 0.0)
    assert report["largest_violation"] == pytest.approx(excess)
    # complementarity: a bound holds the plan only where the plan is on it, on its side
    assert report["multipliers"]
    for knot, state, value in report["multipliers"]:
        assert state == 1 and abs(abs(ours.x[knot, 1]) - VELOCITY_LIMIT) < 1e-6
        assert np.sign(value) == np.sign(ours.x[knot, 1])
    references = [solve_by_transcription(problem, initial_inputs=guess)
                  for guess in (np.zeros((problem.num_knots, 1)), unbounded.u)]
    feasible = [r.cost for r in references if np.abs(r.x[1:, 1]).max() <= VELOCITY_LIMIT * (1 + 1e-6)]
    assert feasible and ours.cost <= min(feasible) * (1 + 5e-3)
    assert ours.cost > unbounded.cost  # the bound costs something


def test_on_a_two_input_arm_the_bounded_plan_matches_snopts_best():
    """Both joint rates bounded at 80 % of the unbounded optimum's peaks: SNOPT's best
    from our default starts and the unbounded optimum is 0.22598 (from the latter); one
    step from the unbounded optimum to the bounds would land in a local optimum at 0.2499."""
    free = make_two_link_arm_problem()
    unbounded = SuccessiveApproximationSolver(free).solve()
    limit = 0.8 * np.abs(unbounded.x[:, 2:]).max(axis=0)
    problem = make_two_link_arm_problem()
    problem.x_min, problem.x_max = np.r_[-np.inf, -np.inf, -limit], np.r_[np.inf, np.inf, limit]
    ours = SuccessiveApproximationSolver(problem).solve()
    assert ours.diagnostics["state_bounds"]["within_tolerance"]
    assert np.all(np.abs(ours.x[1:, 2:]) <= limit * (1 + 1e-6))
    reference = solve_by_transcription(problem, initial_inputs=unbounded.u)
    assert reference.success and np.all(np.abs(reference.x[1:, 2:]) <= limit * (1 + 1e-6))
    assert ours.cost <= reference.cost * (1 + 5e-3)
    assert "unbounded optimum" in ours.diagnostics["refined"] or ours.cost < 0.2499


def test_an_infeasible_bound_ends_infeasible_naming_its_knot_and_state():
    # theta_1 >= 0.01 rad: even the largest torque moves the pendulum by 0.0074 rad in the
    # first step, and the bound can be kept from the second on
    problem = pendulum(x_min=[0.01, np.nan])
    with pytest.warns(SolveWarning, match=r"state 0 at knot 1 \(t = 0.05 s\) by .*no input inside the box"):
        ours = SuccessiveApproximationSolver(problem).solve(np.zeros((problem.num_knots, 1)))
    assert ours.status == "infeasible"
    report = ours.diagnostics["state_bounds"]
    assert (report["knot"], report["state"], report["feasible"]) == (1, 0, False)
    assert ours.u[0, 0] == pytest.approx(problem.u_max[0], abs=1e-9)  # as near as the box allows
    assert np.all(ours.x[2:, 0] >= 0.01 - 1e-6)


def test_the_sweep_reports_the_bounds_without_keeping_them():
    problem = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[np.nan, VELOCITY_LIMIT])
    options = SolverOptions(subproblem="sweep", max_iterations=200)
    leaves = "the plan leaves its state bounds: state 1 at knot .*the sweep keeps"
    with pytest.warns(SolveWarning, match=leaves):
        ours = SuccessiveApproximationSolver(problem, options=options).solve(np.zeros((problem.num_knots, 1)))
    report = ours.diagnostics["state_bounds"]
    assert report["enforced"] is False and report["state"] == 1 and "multipliers" not in report
    assert report["largest_violation"] == pytest.approx(np.abs(ours.x[1:, 1]).max() - VELOCITY_LIMIT)


def _condensed_reference(model, lower, upper, mu, state_lower, state_upper):
    """The bounded subproblem condensed onto the inputs by brute force (dx = S du, S built
    column by column from the linear map) and solved by proxsuite's dense QP with general
    inequalities: (du, multipliers of the state rows)."""
    a, b = model.a, model.b
    num, n, m = b.shape
    size = num * m
    columns = []
    for j in range(size):
        du = np.zeros(size)
        du[j] = 1.0
        dx = np.zeros((num + 1, n))
        for k in range(num):
            dx[k + 1] = a[k] @ dx[k] + b[k] @ du.reshape(num, m)[k]
        columns.append(dx.ravel())
    sens = np.array(columns).T  # ((N+1) n, N m)
    running = np.zeros(((num + 1) * n, (num + 1) * n))
    linear = np.zeros((num + 1) * n)
    for k in range(1, num):
        running[k * n:(k + 1) * n, k * n:(k + 1) * n] = model.lxx[k]
        linear[k * n:(k + 1) * n] = model.lx[k]
    running[num * n:, num * n:] = model.phi_xx
    linear[num * n:] = model.phi_x
    hessian = sens.T @ running @ sens + _block_diag(model.luu) + mu * np.eye(size)
    gradient = sens.T @ linear + model.lu.ravel()
    rows = sens[n:]
    qp = proxsuite.proxqp.dense.QP(size, 0, rows.shape[0], True)
    qp.settings.eps_abs = 1e-12
    qp.init(hessian, gradient, None, None, rows, np.asarray(state_lower)[1:].ravel(),
            np.asarray(state_upper)[1:].ravel(), lower.ravel(), upper.ravel())
    qp.solve()
    return qp.results.x.reshape(num, m), qp.results.z[:rows.shape[0]].reshape(num, n)


def _block_diag(blocks):
    num, m, _ = blocks.shape
    out = np.zeros((num * m, num * m))
    for k in range(num):
        out[k * m:(k + 1) * m, k * m:(k + 1) * m] = blocks[k]
    return out


def test_the_bounded_subproblem_equals_a_condensed_reference_with_its_multipliers():
    rng = np.random.default_rng(3)
    num, n, m = 12, 3, 2
    model = Linearization(
        a=np.eye(n) + 0.1 * rng.standard_normal((num, n, n)), b=0.2 * rng.standard_normal((num, n, m)),
        lx=np.zeros((num, n)), lu=0.1 * rng.standard_normal((num, m)),
        lxx=np.broadcast_to(0.01 * np.eye(n), (num, n, n)).copy(), lux=np.zeros((num, m, n)),
        luu=np.broadcast_to(0.1 * np.eye(m), (num, m, m)).copy(),
        phi_x=np.array([-5.0, 2.0, 0.0]), phi_xx=np.diag([10.0, 1.0, 0.0]))
    lower, upper = -np.ones((num, m)), np.ones((num, m))
    state_lower = np.full((num + 1, n), -np.inf)
    state_upper = np.full((num + 1, n), np.inf)
    state_upper[:, 0], state_lower[:, 1] = 0.3, -0.1  # both held somewhere: checked below
    ours = solve_bounded_lq_subproblem(model, lower, upper, 1e-3, state_lower=state_lower,
                                       state_upper=state_upper)
    du, rows = _condensed_reference(model, lower, upper, 1e-3, state_lower, state_upper)
    assert ours.solved and ours.feasible
    np.testing.assert_allclose(ours.du, du, atol=1e-7)
    np.testing.assert_allclose(ours.state_multipliers[1:], rows, atol=1e-6)
    assert np.any(rows[:, 0] > 1e-3) and np.any(rows[:, 1] < -1e-3)
    assert np.all(ours.dx[1:, 0] <= 0.3 + 1e-8) and np.all(ours.dx[1:, 1] >= -0.1 - 1e-8)
    # bounds no input in the box can meet: elastic, as near as the box allows
    state_lower[:, 2] = 50.0
    elastic = solve_bounded_lq_subproblem(model, lower, upper, 1e-3, state_lower=state_lower,
                                          state_upper=state_upper)
    assert elastic.solved and not elastic.feasible and np.all(np.isfinite(elastic.du))
    assert np.all(np.abs(elastic.du) <= 1.0)


@pytest.mark.parametrize(("options", "message"), [
    ({"state_tolerance": -1e-6}, "state_tolerance must be finite and >= 0"),
    ({"state_tolerance": np.nan}, "state_tolerance must be a finite number, got state_tolerance=nan"),
    ({"tightening_stages": 0}, "tightening_stages"),
    ({"continuation_gap": -1e-3}, "continuation_gap must be finite and >= 0, got continuation_gap=-0.001"),
])
def test_bad_state_bound_options_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        SolverOptions(**options)


def test_the_continuation_is_skipped_where_a_start_is_already_at_the_unbounded_cost():
    """Velocity limits at 98 % of the unbounded plan's peaks on the 3-link URDF arm: the start
    from zero reaches within 0.5 % of the unbounded optimum, which the continuation from that
    optimum cannot go below, so its stages are skipped; run anyway (continuation_gap=0),
    they reach the same cost."""
    arm = dict(effort=[20.0, 10.0, 5.0], velocity=[1.8, 0.6, 0.12], position=[3.0, 3.0, 3.0])
    free = make_planar_arm_problem(within_limits=False, horizon=1.5, time_step=0.02, **arm)
    unbounded = SuccessiveApproximationSolver(free).solve()
    high = np.r_[np.full(3, np.nan), 0.98 * np.abs(unbounded.x[:, 3:]).max(axis=0)]
    problem = free.with_state_bounds(-high, high)
    skipped = SuccessiveApproximationSolver(problem).solve()
    assert skipped.diagnostics["continuation"] == {"unbounded_cost": pytest.approx(unbounded.cost, rel=1e-9),
                                                   "ran": False}
    assert np.count_nonzero(skipped.state_multipliers) > 0  # the limits hold the plan
    ran = SuccessiveApproximationSolver(problem, options=SolverOptions(continuation_gap=0.0)).solve()
    assert ran.diagnostics["continuation"]["ran"]
    assert unbounded.cost <= skipped.cost <= unbounded.cost * (1 + 5e-3)
    assert skipped.cost <= ran.cost * (1 + 1e-6)
