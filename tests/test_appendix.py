"""The Appendix experiment on the box-constrained LQ problem (exact re-solves), as measured.

Measured (docs/appendix.md): at knots where the input sits at a bound, (18) and the truth
both keep it there (error 0) while (28) leaves it (error O(|dx|)); at a free knot (18) and
(28) are wrong to first order; (37) is wrong even at dx -> 0, because r_hat is not the
co-state when a bound is active anywhere after the knot.
"""

import json

import numpy as np
import pytest

from cofc_drake.diagrams.cli import main
from cofc_drake.jobs import appendix


@pytest.fixture(scope="module")
def lq_case():
    problem, solution, options = appendix.lq_case()
    assert solution.converged
    return problem, solution, options


@pytest.fixture(scope="module")
def lq_result(lq_case):
    problem, solution, options = lq_case
    return problem, solution, appendix.measure(problem, solution, options, knots=(5, 20),
                                               epsilons=(1e-2, 3e-3, 1e-3))


def test_the_truth_is_the_re_solved_tail(lq_case):
    """At dx = 0 the re-solve returns the plan itself (the plan is optimal on its tail), to
    the accuracy of the sparse QP that solves the subproblem (measured 4e-9; the corrections
    measured below are 1e-4 and more)."""
    problem, solution, options = lq_case
    du, status = appendix.true_correction(problem, solution, 20, np.zeros(2), options)
    assert np.max(np.abs(du)) < 2e-8
    assert status == "converged"


def test_at_an_active_knot_18_is_exact_and_28_is_first_order(lq_result):
    _, _, result = lq_result
    active = next(k for k in result["knots"] if k["knot"] == 5)
    assert active["active"]
    for entry in active["entries"]:
        assert entry["errors"]["18"] < 1e-9
    assert active["orders"]["28"] == pytest.approx(1.0, abs=0.1)


def test_at_a_free_knot_18_is_wrong_to_first_order_and_37_does_not_vanish(lq_result):
    _, _, result = lq_result
    free = next(k for k in result["knots"] if k["knot"] == 20)
    assert not free["active"]
    assert free["orders"]["18"] == pytest.approx(1.0, abs=0.1)
    smallest = free["entries"][-1]
    assert smallest["errors"]["18"] > 0.5 * smallest["truth_norm"]  # not a small relative error
    assert smallest["errors"]["37"] > 10 * smallest["truth_norm"]  # its du(0) is not 0


def test_cli_writes_json_and_plot(tmp_path):
    assert main(["appendix", "--case", "lq", "--out", str(tmp_path), "--quiet"]) == 0
    result = json.loads((tmp_path / "appendix.json").read_text())
    knots = result["cases"]["lq"]["knots"]
    assert {k["active"] for k in knots} == {True, False}  # both kinds of knot are measured
    for knot in knots:
        assert set(knot["orders"]) == {"18", "37", "28"}
    assert (tmp_path / "appendix.png").stat().st_size > 20_000
