"""State bounds in the problem: validated like the input bounds, read from a MultibodyPlant,
kept by the SNOPT transcription, and reported (not yet enforced) by our solver."""

import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest
from pydrake.examples import PendulumPlant

from cofc_drake import (
    OptimalControlProblem,
    QuadraticRunningCost,
    QuadraticTerminalCost,
    SolverOptions,
    SuccessiveApproximationSolver,
    make_ur10_plant,
    solve_by_transcription,
    state_bounds_of,
    ur10_urdf_path,
)
from cofc_drake.solvers.starts import SolveWarning

VELOCITY_LIMIT = 7.0  # [rad/s]; the unbounded swing-up reaches 7.7 on its way up


def pendulum(**bounds) -> OptimalControlProblem:
    return OptimalControlProblem(
        PendulumPlant(), x0=np.zeros(2), horizon=3.5, time_step=0.05, u_min=[-1.5], u_max=[1.5],
        input_port="tau",
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 10.0]), target=[np.pi, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[0.01]), **bounds)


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


def test_snopt_keeps_the_state_bounds_our_solver_only_reports_for_now():
    free = pendulum()
    unbounded = SuccessiveApproximationSolver(free, options=SolverOptions(max_iterations=200)).solve()
    assert np.abs(unbounded.x[:, 1]).max() > VELOCITY_LIMIT + 0.5  # the bound matters here
    problem = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[np.nan, VELOCITY_LIMIT])
    with pytest.warns(SolveWarning, match="the plan leaves its state bounds: state 1 at knot"):
        ours = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=200)).solve()
    report = ours.diagnostics["state_bounds"]
    assert report["enforced"] is False and report["state"] == 1
    assert report["largest_violation"] == pytest.approx(np.abs(ours.x[1:, 1]).max() - VELOCITY_LIMIT)
    reference = solve_by_transcription(problem, initial_inputs=unbounded.u)
    assert reference.success
    # its inputs rolled out on our map keep the bound to SNOPT's feasibility tolerance
    assert np.abs(reference.x[1:, 1]).max() <= VELOCITY_LIMIT * (1 + 1e-5)
    assert reference.cost > unbounded.cost  # the bound costs something
