"""Fig. 2 as our run measures it (the paper's claims about its six responses).

These are regression tests of our own measured run, not of the paper's figure:
the ordering asserted here is the one we measured with the project defaults, and
docs/comparisons.md and the README say which paper claims it does and does not match.
"""

import pathlib

import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake import testing
from cofc_drake.diagrams.vsa_case_study import RESPONSES, plan_shape
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver

GOLDENS = pathlib.Path(__file__).parent / "goldens"


@pytest.fixture(scope="module")
def costs(vsa_experiment, vsa_responses):
    return {name: vsa_experiment.summary(log)["normalized"] for name, log in vsa_responses.items()}


def test_all_six_responses_hold_their_invariants(vsa_experiment, vsa_responses):
    assert list(vsa_responses) == list(RESPONSES)
    problem = vsa_experiment.problem
    for name, log in vsa_responses.items():
        assert testing.check_invariants(log, u_min=problem.u_min, u_max=problem.u_max, max_fallbacks=0,
                                        max_deadline_misses=0) == [], name
        assert log.t[-1] == pytest.approx(10.0)


@pytest.mark.parametrize("name", RESPONSES)
def test_each_response_matches_its_golden_run(vsa_responses, golden, name):
    """The six runs of Fig. 2 against the goldens recorded with the project's defaults
    (``pytest --update-goldens`` re-records them, deliberately); any change of the solver,
    a controller or the plant that moves a run by more than 1e-6 shows here, with the
    time and signal where it starts."""
    golden(vsa_responses[name], GOLDENS / f"vsa_fig2_{name}.npz")


def test_unperturbed_baseline_is_the_lowest_cost(costs):
    assert costs["baseline_unperturbed"] == 1.0
    assert min(v for k, v in costs.items() if k != "baseline_unperturbed") > 1.5


def test_the_plan_is_the_optimum_snopt_cannot_improve(vsa_solved):
    """The default solve's plan is a local optimum of the discrete problem to an
    independent solver: SNOPT on the transcription, started from it, lowers it by less than
    1e-6 (measured: it ends at the same cost to 2e-10)."""
    problem, solution = vsa_solved
    polished = solve_by_transcription(problem, initial_inputs=solution.u)
    assert polished.cost >= solution.cost * (1 - 1e-6), (polished.cost, solution.cost)
    assert solution.cost < 7.33e-5  # SNOPT's DirectCollocation from the analytic law, measured


def test_the_plan_is_bang_bang(vsa_solved):
    """Measured: at a bound at 99.5 % of the knots (5 interior knots, where it switches), 9 switches."""
    _, solution = vsa_solved
    shape = plan_shape(solution, 0.0, 1.0)
    assert shape["bound_fraction"] > 0.99
    assert 5 <= shape["switches"] <= 15


def test_ci_rejects_the_perturbation_better_than_feedforward_and_the_analytic_law(costs):
    # Measured: CI 6.4, analytic law 460, feed-forward 3226 (normalised).
    assert costs["ci"] < 0.01 * costs["feedforward"]
    assert costs["ci"] < 0.05 * costs["analytic_law"]


def test_cii_improves_on_ci(costs):
    # Measured: CII 2.45 against CI 6.4.
    assert costs["cii"] < 0.6 * costs["ci"]


def test_gated_offline_feedback_is_close_to_feedforward_around_the_optimum(vsa_solved, vsa_responses,
                                                                           costs):
    """The paper: responses 1 and 2 coincide because u_opt is saturated throughout.

    Around the optimum the plan is at a bound at all but 5 of 1000 knots (the switching
    knots: fractional switch times). Only there does the gate let the unconstrained
    feedback of (18) in, so the two responses nearly coincide (Fig. 2's joint angles
    overlap), but not exactly: measured gated 2710 against feed-forward 3226 (around the
    previous, 4.5x worse plan: 10.9 against 44.5).
    """
    u = vsa_solved[1].u[:, 0]
    interior = np.mean((u > 1e-6) & (u < 1 - 1e-6))
    assert 0 < interior < 0.01
    assert 0.5 * costs["feedforward"] < costs["offline_gated_feedback"] < costs["feedforward"]
    q_gated = vsa_responses["offline_gated_feedback"].x[:, 0]
    q_feedforward = vsa_responses["feedforward"].x[:, 0]
    assert np.max(np.abs(q_gated - q_feedforward)) < 0.1  # rad, on a swing of 0.6 rad


def test_analytic_law_beats_feedforward_but_not_ci(costs):
    """Around the true optimum the perturbed feed-forward is very costly (3226 times the
    baseline), and the analytic law (24), a feedback, does better (460), though far
    worse than CI (6.4). Around the earlier, 4.5x worse plan it was the other way round."""
    assert costs["analytic_law"] < 0.3 * costs["feedforward"]
    assert costs["analytic_law"] > 20 * costs["ci"]


def test_new_solutions_drop_what_was_built_from_the_old_ones(vsa_scenario):
    """`use_solutions` (what every `solve` ends with) replaces the plan the controllers follow
    and the baseline, and keeps the problems: a second solve cannot reuse a stale plan."""
    experiment = vsa_experiment_for(vsa_scenario, horizon=1.0, max_iterations=5)
    problem = experiment.problem
    first = experiment.make_controller("ci").policy.solution
    assert first is experiment.solution
    baseline = experiment.baseline_cost()
    solver = SuccessiveApproximationSolver(problem, options=experiment.run.solver)
    other = solver.solution_from_inputs(np.ones_like(first.u))  # another plan of the same problem
    assert other.cost != first.cost
    experiment.use_solutions({"vsa": other})
    assert experiment.make_controller("ci").policy.solution is other
    assert experiment.problem is problem
    assert experiment.baseline_cost() != baseline  # the feed-forward of the new plan, run again
