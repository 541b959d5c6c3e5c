"""Fig. 2 as our run measures it (reading.md section 4, claims 1-6).

These are regression tests of our own measured run, not of the paper's figure:
the ordering asserted here is the one we measured with the project defaults, and
the closing note of issue #2 says which paper claims it does and does not match.
"""

import numpy as np
import pytest
from cofc_drake.diagrams.vsa_case_study import RESPONSES


@pytest.fixture(scope="module")
def costs(vsa_case_study):
    return vsa_case_study.normalized_costs()


def test_all_six_responses_ran_without_fallback(vsa_case_study):
    assert set(vsa_case_study.responses) == set(RESPONSES)
    for name, log in vsa_case_study.responses.items():
        assert np.all(log.status[1:, 1] == 0), name
        assert np.all((log.u >= 0) & (log.u <= 1)), name
        assert log.t[-1] == pytest.approx(10.0)


def test_unperturbed_baseline_is_the_lowest_cost(costs):
    assert costs["baseline_unperturbed"] == 1.0
    assert min(v for k, v in costs.items() if k != "baseline_unperturbed") > 1.5


def test_ci_rejects_the_perturbation_better_than_feedforward_and_the_analytic_law(costs):
    # Measured: CI ~6.8, feed-forward ~44, analytic law ~98 (normalised).
    assert costs["ci"] < 0.3 * costs["feedforward"]
    assert costs["ci"] < 0.1 * costs["analytic_law"]


def test_cii_improves_on_ci(costs):
    # Measured: CII ~2.1 against CI ~6.8.
    assert costs["cii"] < 0.6 * costs["ci"]


def test_gated_offline_feedback_is_not_feedforward_in_our_run(vsa_case_study, costs):
    """The paper: responses 1 and 2 coincide because u_opt is saturated throughout.

    Our discrete optimum is saturated except at the knots where it switches
    (fractional switch times, about 2 % of the knots). There the gate lets the
    unconstrained feedback of (18) in, with the large gain of a small cQP
    Hessian, which moves the switching times. Measured: gated ~11 against
    feed-forward ~44. (Whether gated beats CI depends on the plan's last digits:
    with a slightly less converged plan it scored 2.2 against CI's 5.3.)
    """
    u = vsa_case_study.solution.u[:, 0]
    interior = np.mean((u > 1e-6) & (u < 1 - 1e-6))
    assert 0 < interior < 0.05
    assert costs["offline_gated_feedback"] < 0.5 * costs["feedforward"]


def test_analytic_law_is_worst_in_our_run(costs):
    """Finite actuator bandwidth (alpha = 5/s) makes (24) switch late: in our run it ends
    with more energy than plain feed-forward, which the paper does not report."""
    assert costs["analytic_law"] > max(costs["feedforward"], costs["offline_gated_feedback"])
