"""The numba-compiled loops against the Python loops they replace (``compiled=False``)."""

import numpy as np
import pytest
from pydrake.examples import AcrobotPlant

from cofc_drake import compiled
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.dynamics import DiscreteDynamics
from cofc_drake.linearization import value_recursion
from cofc_drake.plants.variable_stiffness_joint import VariableStiffnessJoint
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver


def pair(system, integrator="rk4", **kwargs):
    return (DiscreteDynamics(system, time_step=0.01, integrator=integrator, **kwargs),
            DiscreteDynamics(system, time_step=0.01, integrator=integrator, compiled=False, **kwargs))


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_compiled_step_and_rollout_equal_the_python_loops(integrator):
    fast, slow = pair(AcrobotPlant(), integrator, input_port="elbow_torque")
    assert fast.kernels is not None and slow.kernels is None
    rng = np.random.default_rng(0)
    x0, u = rng.uniform(-1, 1, 4), rng.uniform(-2, 2, (300, 1))
    np.testing.assert_allclose(fast.rollout(x0, u, 0.3), slow.rollout(x0, u, 0.3), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.step(x0, u[0], 0.2), slow.step(x0, u[0], 0.2), rtol=1e-14, atol=1e-14)
    # a strided, read-only view is accepted (copied to the compiled layout), not recompiled for
    view = np.broadcast_to(x0, (2, 4))[0]
    np.testing.assert_allclose(fast.step(view, u[0]), slow.step(view, u[0]), rtol=1e-14, atol=1e-14)


# a 1 s horizon leaves most of the joint's energy: the solve says so
@pytest.mark.filterwarnings("ignore::cofc_drake.starts.SolveWarning")
def test_compiled_backward_recursion_and_forward_passes_equal_the_python_loops():
    system = VariableStiffnessJoint()
    fast, _ = pair(system, input_port="actuator_position")
    rng = np.random.default_rng(1)
    num, n = 60, 4
    a = np.eye(n) + 0.05 * rng.normal(size=(num, n, n))
    lxx = np.einsum("kij,klj->kil", a, a) * 0.01
    lx = rng.normal(size=(num, n))
    R_end, r_end = np.diag([3.0, 1.0, 0.0, 0.0]), rng.normal(size=n)
    got = fast.kernels.value_recursion(a, lxx, lx, R_end, r_end)
    want = value_recursion(a, lxx, lx, r_end, R_end)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    # the two forward passes, through a whole solve: the same iterates to rounding
    costs = []
    for dynamics_compiled in (True, False):
        problem = OptimalControlProblem(
            system, x0=[0.6, 0, 0, 0], horizon=1.0, time_step=0.01, u_min=[0.0], u_max=[1.0],
            input_port="actuator_position",
            terminal_cost=QuadraticTerminalCost(weight=np.diag([1.0, 0.1, 0.0, 0.0]), target=[0.0] * 4),
            running_cost=QuadraticRunningCost(num_states=4, num_inputs=1, input_weight=[1e-3]),
            compiled=dynamics_compiled)
        assert (problem.dynamics.kernels is not None) == dynamics_compiled
        for subproblem in ("proximal", "sweep"):
            solution = SuccessiveApproximationSolver(problem, options=SolverOptions(
                subproblem=subproblem, max_iterations=15, starts=["midpoint"], random_starts=0,
                coarsening=1)).solve()
            costs.append((subproblem, solution.cost, solution.u))
    for (name, cost, u), (_, cost_py, u_py) in zip(costs[:2], costs[2:], strict=True):
        assert cost == pytest.approx(cost_py, rel=1e-10), name
        np.testing.assert_allclose(u, u_py, atol=1e-8)


def test_what_numba_cannot_compile_leaves_the_python_loops_with_a_warning(tmp_path, monkeypatch):
    with pytest.warns(RuntimeWarning, match="the compiled loops are not available"):
        assert compiled.load_kernels(["X[0] +* 2"], "rk4", 1) is None
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv(compiled.CACHE_ENV, str(blocked))
    with pytest.warns(RuntimeWarning, match="the compiled loops are not available"):
        assert compiled.load_kernels(["-X[0] + 0.5 * U[0]"], "rk4", 1) is None
