"""A closed-loop run's log on the knots: what the reports, the sweeps and the tutorials read."""

import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake.experiment import RunLog


@pytest.fixture(scope="module")
def short(vsa_scenario):
    return vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=100)


def test_feedforward_on_a_perfect_model_costs_what_the_plan_costs(short):
    """Unperturbed feed-forward on the model itself: the run's cost, computed through the
    log's knot alignment, is the plan's to 1e-6 (the plant is integrated by RK5 to 1e-9,
    the plan by one RK4 step per period). Read without the one-sample shift (u[k] as the
    input of [t_k, t_{k+1})), the logged inputs are the plan's a period late."""
    log = short.simulate("feedforward", perturbed=False)
    problem, solution = short.problem, short.solution
    x, u = log.knot_trajectory(problem.num_knots)
    np.testing.assert_array_equal(u, solution.u)  # feed-forward plays the plan's inputs
    assert log.cost(problem) == pytest.approx(solution.cost, rel=1e-6)
    assert np.abs(x - solution.x).max() < 1e-6
    unshifted = log.u[:problem.num_knots]
    assert np.any(unshifted != solution.u) and np.array_equal(unshifted[1:], solution.u[:-1])


def test_a_short_log_names_the_missing_samples():
    log = RunLog("ci", t=np.zeros(3), x=np.zeros((3, 2)), u=np.zeros((3, 1)), status=np.zeros((3, 7)),
                 wall_seconds=0.0)
    with pytest.raises(ValueError, match="the run has 3 samples; 5 knots need 6"):
        log.knot_trajectory(5)
