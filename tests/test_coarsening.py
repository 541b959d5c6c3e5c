"""The coarse grid of the multi-start is used only where its step is one the integrator can take."""

import warnings

import numpy as np
import pytest

from cofc_drake import SuccessiveApproximationSolver, solve_by_transcription
from cofc_drake.plants.drake_examples import make_acrobot_swing_up_problem, make_pendulum_swing_up_problem
from cofc_drake.plants.thermal import make_jacketed_reactor_problem
from cofc_drake.solvers.coarsening import STABILITY_EXCESS, faithful_coarse_problem, step_growth_excess


def test_a_stiff_plant_is_solved_on_its_own_grid_to_snopts_optimum():
    problem = make_jacketed_reactor_problem()
    coarse = problem.with_time_step(0.1)
    with np.errstate(all="ignore"):  # what the 5x coarser grid does to every start
        x = coarse.dynamics.rollout(coarse.x0, np.full((coarse.num_knots, 1), 330.0))
    assert not np.all(np.isfinite(x))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # compiled loops, and nothing doubtful about the result
        ours = SuccessiveApproximationSolver(problem).solve()
    record = ours.diagnostics["coarsening"]
    assert record["asked"] == 5 and record["factor"] < 5 and record["rejected"][5] > STABILITY_EXCESS
    best = min(solve_by_transcription(problem, initial_inputs=np.full((problem.num_knots, 1), u)).cost
               for u in (280.0, 330.0, 370.0))
    assert ours.cost <= best * (1 + 1e-6), (ours.cost, best)


@pytest.mark.parametrize("make", [make_pendulum_swing_up_problem, make_acrobot_swing_up_problem])
def test_smooth_plants_keep_the_coarsening_asked_for(make):
    """The acrobot is chaotic, but its step is well inside RK4's region where its plans start."""
    problem = make()
    coarse, record = faithful_coarse_problem(problem, 5)
    assert coarse is not None and record == {"asked": 5, "factor": 5, "rejected": {}}


def test_the_step_excess_is_rk4s_gain_over_the_flows_and_semi_implicit_eulers_instability():
    # one decaying mode, H lambda = -2.4: RK4 keeps R(-2.4) = 1 - 2.4 + 2.88 - 2.304 + 1.3824
    expected = (1 - 2.4 + 2.4 ** 2 / 2 - 2.4 ** 3 / 6 + 2.4 ** 4 / 24) - np.exp(-2.4)
    assert step_growth_excess(np.array([[-60.0]]), 0.04, "rk4") == pytest.approx(expected, rel=1e-12)
    assert step_growth_excess(np.array([[-60.0]]), 0.005, "rk4") < 1e-4  # H lambda = -0.3
    # an undamped oscillator of 30 rad/s: semi-implicit Euler is stable for H w < 2
    oscillator = np.array([[0.0, 1.0], [-900.0, 0.0]])
    assert abs(step_growth_excess(oscillator, 0.05, "semi_implicit_euler")) < 1e-9  # H w = 1.5
    assert step_growth_excess(oscillator, 0.08, "semi_implicit_euler") > 0.5  # H w = 2.4
