"""The compiled rigid-body kernels and loops against independent references.

M(q), M(q)^-1 u and its q-derivative come from pinocchio's CRBA and analytic ABA
derivatives (themselves checked against Drake in test_pinocchio_bridge.py); the UR10's
compiled discrete map, Jacobians and forward pass from the Python loops they replace;
the compiled box QP from `BoxQP`.
"""

import numpy as np
import pinocchio
import pytest
from test_pinocchio_bridge import branched_plant

from cofc_drake.controllers.updated import UpdatedConstrainedFeedbackPolicy
from cofc_drake.diagrams.ur10_experiment import Ur10Scenario, subtask_problem
from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.dynamics.linearization import linearize
from cofc_drake.dynamics.pinocchio_bridge import PinocchioModel
from cofc_drake.kernels import multibody as multibody_kernels
from cofc_drake.kernels.qp import box_qp
from cofc_drake.plants.ur10 import ComputedTorqueModel, ModelError, make_ur10_plant
from cofc_drake.qp.box_qp import BoxQP
from cofc_drake.solvers.solver import SuccessiveApproximationSolver


@pytest.mark.parametrize("plant", ["ur10_with_payload", "branched"])
def test_inertia_acceleration_and_its_derivative_equal_pinocchios(plant):
    """On the UR10 with a payload, and on a tree with branches, a prismatic joint and
    unaligned axes: M(q) to 1e-13, M^-1 u and d(M^-1 u)/dq to 1e-11 (relative)."""
    drake_plant = (make_ur10_plant(model_error=ModelError(payload_mass=0.5)) if plant == "ur10_with_payload"
                   else branched_plant())
    model = PinocchioModel(drake_plant, gravity=False).model
    data = model.createData()
    tree = multibody_kernels.tree_of(model).arrays()
    n = model.nv
    rng = np.random.default_rng(4)
    for _ in range(4):
        q, u = rng.uniform(-3.0, 3.0, n), rng.uniform(-20.0, 20.0, n)
        mass = np.empty((n, n))
        multibody_kernels.mass_matrix(tree, q, mass)
        reference = pinocchio.crba(model, data, q)
        reference = np.triu(reference) + np.triu(reference, 1).T
        assert np.abs(mass - reference).max() <= 1e-13 * np.abs(reference).max()
        a, d_q, inverse = np.empty(n), np.empty((n, n)), np.empty((n, n))
        assert multibody_kernels.acceleration_jacobian(tree, q, u, a, d_q, inverse)
        pinocchio.computeABADerivatives(model, data, q, np.zeros(n), u)
        np.testing.assert_allclose(a, data.ddq, rtol=0, atol=1e-11 * np.abs(data.ddq).max())
        np.testing.assert_allclose(d_q, data.ddq_dq, rtol=0, atol=1e-11 * np.abs(data.ddq_dq).max())
        minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
        np.testing.assert_allclose(inverse, minv, rtol=0, atol=1e-11 * np.abs(minv).max())
        alone = np.empty(n)
        assert multibody_kernels.acceleration(tree, q, u, alone)
        np.testing.assert_allclose(alone, a, rtol=0, atol=1e-13 * np.abs(a).max())
    # a configuration that is not finite gives no acceleration, not a wrong one
    out = np.empty(n)
    assert not multibody_kernels.acceleration(tree, np.full(n, np.nan), np.ones(n), out)
    assert np.isnan(out).all()


@pytest.fixture(scope="module")
def ur10_maps():
    system = ComputedTorqueModel(model_error=ModelError(payload_mass=0.5))
    kwargs = dict(time_step=0.001, integrator="semi_implicit_euler")
    compiled, python = DiscreteDynamics(system, **kwargs), DiscreteDynamics(system, compiled=False, **kwargs)
    assert compiled.kernels is not None and compiled.kernels.has_jacobians and python.kernels is None
    return compiled, python


def test_the_ur10_maps_compiled_step_rollout_and_jacobians_equal_the_python_ones(ur10_maps):
    compiled, python = ur10_maps
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(-2, 2, (40, 6)), rng.uniform(-1, 1, (40, 6))], axis=1)
    u = rng.uniform(-30, 30, (40, 6))
    t = 0.001 * np.arange(40)
    np.testing.assert_allclose(compiled.step(x[0], u[0]), python.step(x[0], u[0]), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(compiled.rollout(x[0], u), python.rollout(x[0], u), rtol=1e-11, atol=1e-11)
    for ours, theirs in zip(compiled.steps_and_jacobians(x, u, t), python.steps_and_jacobians(x, u, t),
                            strict=True):
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12 * max(np.abs(theirs).max(), 1.0))


@pytest.mark.parametrize("floor", [1e-9, 5.0])
def test_the_semi_implicit_backward_pass_equals_the_dense_recursion_and_cqp(ur10_maps, floor):
    """R, r of (11)-(12) and the cQPs (13) of CII's compiled preparation, read from the rows
    of v+ alone, against the dense products in numpy on a random semi-implicit Euler map
    (A = [1 0; 0 0] + [h 1; 1] L, B = [h 1; 1] B_v), with a Hessian floor that is inactive
    (1e-9) and one that lifts every H (5)."""
    module = ur10_maps[0].kernels._module
    rng = np.random.default_rng(7)
    num, n, m, h = 9, 12, 6, 0.01
    nq = n // 2
    low, low_b = rng.normal(size=(num, nq, n)), rng.normal(size=(num, nq, m))
    c = np.vstack([h * np.eye(nq), np.eye(nq)])
    a = np.diag(np.r_[np.ones(nq), np.zeros(nq)]) + c @ low
    b = c @ low_b
    lxx = rng.normal(size=(num, n, n))
    lx, lu = rng.normal(size=(num, n)), rng.normal(size=(num, m))
    end = rng.normal(size=(n, n))
    phi_xx, phi_x = end @ end.T, rng.normal(size=n)
    hw = h * np.diag(rng.uniform(0.1, 1.0, m))
    R, r, hess, gain, grad = module.semi_implicit_backward(a, b, lxx, lx, phi_xx, phi_x, hw, lu, h, floor)
    R_ref, r_ref = np.empty((num + 1, n, n)), np.empty((num + 1, n))
    R_ref[num], r_ref[num] = phi_xx, phi_x
    for k in range(num - 1, -1, -1):
        R_ref[k] = 0.5 * (lxx[k] + lxx[k].T) + a[k].T @ R_ref[k + 1] @ a[k]
        r_ref[k] = lx[k] + a[k].T @ r_ref[k + 1]
    raw = hw + np.einsum("kji,kjl,klm->kim", b, R_ref[1:], b)
    lifted = np.array([h_k + max(0.0, floor - np.linalg.eigvalsh(h_k)[0]) * np.eye(m) for h_k in raw])
    assert floor < 1.0 or (lifted != raw).any()  # the large floor does lift
    scale = np.abs(R_ref).max()
    np.testing.assert_allclose(R, R_ref, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-13 * np.abs(r_ref).max())
    np.testing.assert_allclose(hess, lifted, rtol=0, atol=1e-12 * np.abs(lifted).max())
    np.testing.assert_allclose(gain, np.einsum("kji,kjl,kls->kis", b, R_ref[1:], a), rtol=0,
                               atol=1e-13 * scale)
    np.testing.assert_allclose(grad, lu + np.einsum("kji,kj->ki", b, r_ref[1:]), rtol=0,
                               atol=1e-13 * np.abs(r_ref).max())


def test_the_compiled_forward_pass_with_box_qps_equals_the_python_one(ur10_maps, monkeypatch):
    """The sweep's forward pass (13)-(14) on a UR10 reach with active torque bounds: the
    compiled loop (box QPs in numba) and the numpy loop it falls back to (`BoxQP`) give
    the same inputs."""
    problem = subtask_problem("AB", Ur10Scenario(time_step=0.05))
    assert problem.dynamics.kernels is not None
    solver = SuccessiveApproximationSolver(problem)
    u = np.clip(np.random.default_rng(6).normal(0.0, 30.0, (problem.num_knots, 6)),
                problem.u_min, problem.u_max)
    x = problem.dynamics.rollout(problem.x0, u)
    plan = solver.linearize(0, x, u)
    results = {}
    loops = problem.dynamics.loops
    results[True] = solver.forward(plan, 1e-3)
    with monkeypatch.context() as patch:
        patch.setattr(loops, "sweep_forward", loops.fallback.sweep_forward)
        results[False] = solver.forward(plan, 1e-3)
    (x_c, u_c, cost_c, step_c), (x_p, u_p, cost_p, step_p) = results[True], results[False]
    at_bounds = np.isclose(u_p, problem.u_min) | np.isclose(u_p, problem.u_max)
    assert at_bounds.any()  # the QPs matter
    np.testing.assert_allclose(u_c, u_p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x_c, x_p, rtol=0, atol=1e-9)
    assert cost_c == pytest.approx(cost_p, rel=1e-10) and step_c == pytest.approx(step_p, rel=1e-10)
    assert linearize(problem, x_c, u_c, start_knot=0).a.shape == (problem.num_knots, 12, 12)


def test_the_compiled_box_qp_is_the_exact_solution_or_says_it_is_not():
    rng = np.random.default_rng(7)
    reference = BoxQP(6)
    solved = 0
    for _ in range(200):
        root = rng.normal(size=(6, 6))
        hessian = root @ root.T + 0.1 * np.eye(6)
        gradient = rng.normal(0.0, 3.0, 6)
        lower, upper = -rng.uniform(0.1, 1.0, 6), rng.uniform(0.1, 1.0, 6)
        x = np.linalg.solve(hessian, -gradient)  # the unconstrained minimiser starts it
        if box_qp(hessian, gradient, lower, upper, x):
            solved += 1
            expected = reference.solve(hessian, gradient, lower, upper).x
            np.testing.assert_allclose(x, expected, rtol=0, atol=1e-10)
    assert solved >= 190  # the exceptions go to BoxQP in Python
    indefinite = np.diag([1.0, -1.0, 1.0, 1.0, 1.0, 1.0])
    assert not box_qp(indefinite, np.ones(6), -np.ones(6), np.ones(6), np.zeros(6))


@pytest.mark.parametrize("cap", [10, None])
def test_cii_preparation_as_one_compiled_call_equals_the_python_one(cap):
    """CII's preparation on the UR10 as one compiled call (`compiled_iteration`: roll-out,
    model, backward pass, Hessian floor, forward passes with mu raised until the cost drops)
    gives the plan, cQP and mu of the step-by-step Python path, over steps off the plan."""
    problem = subtask_problem("AB", Ur10Scenario(time_step=0.01, plan_within_limits=False))
    solution = SuccessiveApproximationSolver(problem).solve()
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=cap)
    solver = policy._solver
    assert solver._compiled_costs() is not None
    memory = policy.initial_memory()
    for k in range(8):
        local = k - memory.plan.start_knot
        x = memory.plan.x[local] + 1e-2 * np.sin(k + np.arange(12))
        fused = policy.prepare(k, x, memory.plan.u[local], memory)
        assert solver.compiled_iteration(k + 1, x, memory.plan.u[local], fused.plan.u,
                                         fused.plan.terminal_cost, memory.regularization) is not None
        solver._iteration_costs = False  # the step-by-step Python path
        try:
            python = policy.prepare(k, x, memory.plan.u[local], memory)
        finally:
            solver._iteration_costs = None
        for name in ("u", "x", "hessian", "feedback_gain", "gradient", "R", "r"):
            ours, theirs = getattr(fused.plan, name), getattr(python.plan, name)
            # the cQP Hessians' condition numbers near 1e8 make rounding ~1e-8 of the scale
            np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6 * max(np.abs(theirs).max(), 1.0),
                                       err_msg=name)
        np.testing.assert_allclose(fused.plan.model.a, python.plan.model.a, rtol=0, atol=1e-9)
        assert fused.plan.cost == pytest.approx(python.plan.cost, rel=1e-9)
        assert fused.regularization == python.regularization and fused.plan.start_knot == k + 1
        memory = fused
