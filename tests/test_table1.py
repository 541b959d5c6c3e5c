"""Table I's structure (no timing in tests): what each controller's step works on, against nT."""

import json

import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake.controllers import (
    ConstrainedFeedbackController,
    RealTimeIterationController,
    UpdatedConstrainedFeedbackController,
)
from cofc_drake.experiment import Experiment
from cofc_drake.jobs import table1


@pytest.fixture(scope="module")
def short_vsa(vsa_scenario):
    experiment = vsa_experiment_for(vsa_scenario, horizon=1.0, max_iterations=50)
    return experiment.problem, experiment.solution


def test_fit_slope_recovers_a_power_law():
    horizons = np.array([5, 10, 50, 200])
    assert table1.fit_slope(horizons, 3e-6 * horizons ** 2.5) == pytest.approx(2.5, abs=1e-12)
    assert table1.fit_slope([5, 5], [1e-4, 2e-4]) is None  # one horizon: no slope


@pytest.mark.parametrize("horizon", [4, 8, 16])
def test_step_work_grows_as_table_i_says(short_vsa, horizon):
    """CI's QP has m variables whatever nT; CII re-linearises nT knots; RTI's QP has m nT
    variables and a dense (m nT)^2 Hessian, so its factorisation costs O((m nT)^3)."""
    problem, solution = short_vsa
    m = problem.num_inputs
    ci = ConstrainedFeedbackController(solution).policy
    assert ci.num_qp_variables == m
    cii = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=horizon).policy
    x = solution.x[0] + 1e-3
    prepared = cii.prepare(0, x, solution.u[0], cii.initial_memory())
    assert len(prepared.plan.u) == horizon and prepared.plan.R.shape[0] == horizon + 1
    rti = RealTimeIterationController(problem, solution=solution, horizon_knots=horizon).policy
    window = rti.window(1, solution.u[1:], x)
    assert window.hessian.shape == (m * horizon, m * horizon)
    assert np.count_nonzero(np.abs(window.hessian) > 1e-14) > 0.5 * (m * horizon) ** 2  # dense
    assert window.state_gain.shape == (m * horizon, problem.num_states)


def test_measure_writes_every_controller_and_slope(short_vsa, tmp_path):
    problem, solution = short_vsa
    result = table1.measure(problem, solution, [4, 8], steps=2)
    assert set(result["slopes"]) == {"ci", "cii", "rti"}
    for values in result["seconds_per_step"].values():
        assert len(values) == 2 and all(v > 0 for v in values)
    table1.plot({"cases": {"vsa": result}}, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 10_000
    json.dumps(result)  # JSON-ready


def test_quick_leaves_the_slow_closed_loops_out_and_estimates_them(tmp_path, capsys):
    from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario

    experiment = Experiment(Ur10Case(), Ur10Scenario(cycles=1))
    results = table1.run(tmp_path, [experiment], steps=1, progress=False, horizons={"ur10": [5, 50]},
                         slow=False)
    assert set(results["closed_loop"]["ur10"]) == {"feedforward", "ci", "riccati_cqp", "saturated_lqr"}
    skipped = results["skipped"]["ur10"]
    assert set(skipped) == {"cii", "rti"} and all(seconds > 0 for seconds in skipped.values())
    assert "without --quick they run" in capsys.readouterr().out
