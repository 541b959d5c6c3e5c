"""The tutorials run (shortened) so they cannot rot."""

import pathlib
import re
import runpy
import subprocess
import sys

import numpy as np
import pytest

from cofc_drake.experiment import load_scenario, scenario_dict, with_changes
from cofc_drake.solvers.solver import SolverOptions

TUTORIALS = pathlib.Path(__file__).resolve().parents[1] / "tutorials"


def test_tutorial_01_runs_and_the_feedback_rejects_the_pulse(tmp_path):
    module = runpy.run_path(str(TUTORIALS / "01_variable_stiffness_joint.py"))
    result = module["main"](tmp_path, 2.0)
    assert result["solution"].num_knots == 200
    energies = result["energies"]
    assert energies["unperturbed"] == pytest.approx(result["solution"].cost, rel=1e-3)
    assert energies["perturbed"] > energies["unperturbed"]
    assert (tmp_path / "tutorial01.png").stat().st_size > 10_000
    assert "meshcat" in (tmp_path / "tutorial01_replay.html").read_text().lower()


def test_readme_example_runs():
    readme = (TUTORIALS.parent / "README.md").read_text()
    code = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert code, "README has no Python example"
    namespace = {}
    exec(compile(code[0], "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["context"].get_time() == pytest.approx(3.0)
    assert namespace["solution"].num_knots == 300


def test_tutorial_02_runs_and_ci_beats_feedforward(tmp_path):
    module = runpy.run_path(str(TUTORIALS / "02_ur10_reaching.py"))
    result = module["main"](tmp_path, 0.01)
    assert result["solution"].num_knots == 150 and result["solution"].converged
    errors = result["errors"]
    # measured: feed-forward 2.6 rad, CI 0.068 rad at T
    assert errors["CI"] < 0.15 and errors["CI"] < 0.1 * errors["feed-forward"]
    for _, _, u in result["runs"].values():
        assert np.all(np.abs(u) <= module["U_MAX"])
    assert (tmp_path / "tutorial02.png").stat().st_size > 20_000
    assert "meshcat" in (tmp_path / "tutorial02_replay.html").read_text().lower()


def test_tutorial_03_runs_ci_on_a_plant_it_does_not_know(tmp_path):
    module = runpy.run_path(str(TUTORIALS / "03_bring_your_own_plant.py"))
    result = module["main"](tmp_path, 0.01)
    assert result["solution"].converged
    assert result["saturated_fraction"] > 0.3  # the force limit shapes the plan
    errors = result["errors"]
    # measured: feed-forward 1.52, saturated LQR 0.96, CI 0.20 (|x(T) - upright|)
    assert errors["CI"] < 0.4 and errors["CI"] < 0.5 * errors["saturated LQR (28)"]
    assert errors["CI"] < 0.5 * errors["feed-forward"]
    limit = module["FORCE_LIMIT"]
    for _, _, u in result["runs"].values():
        assert np.all(np.abs(u) <= limit)
    messages = result["messages"]
    assert "continuous state" in messages["discrete state"]
    assert "input_port='force'" in messages["unknown input"] and "actuation" in messages["unknown input"]
    assert (tmp_path / "tutorial03.png").stat().st_size > 20_000


def test_tutorial_04_a_third_experiment_runs_through_the_projects_own_jobs(tmp_path):
    module = runpy.run_path(str(TUTORIALS / "04_acrobot_experiment.py"))
    quick = with_changes(module["AcrobotScenario"](), solver=SolverOptions(max_iterations=60, starts=["zero"],
                                                                             random_starts=0))
    result = module["main"](tmp_path, quick, runs=2, progress=False)
    experiment = result["experiment"]
    # feed-forward on the perfect model reproduces the plan's own cost through the run's summary
    unperturbed = experiment.summary(experiment.simulate("feedforward", perturbed=False))
    assert unperturbed["normalized"] == pytest.approx(1.0, abs=1e-3)
    responses = result["results"]["responses"]
    assert set(responses) == {"feedforward", "saturated_lqr", "ci"}
    # measured: perturbed feed-forward 2752x the plan's cost, CI 1.03, saturated LQR 1.03
    assert responses["feedforward"]["normalized"] > 100
    assert responses["ci"]["normalized"] < 0.01 * responses["feedforward"]["normalized"]
    assert all(entry["bound_violations"] == 0 for entry in responses.values())
    assert result["sweep"]["ci"]["runs"] == 2
    for name in ("report/results.json", "report/acrobot.png", "report/replay.html",
                 "sweep/runs.jsonl", "sweep/sweep.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    again = load_scenario(module["AcrobotScenario"], tmp_path / "report" / "scenario.yaml")
    assert scenario_dict(again) == scenario_dict(quick)  # the written scenario is the run's


@pytest.mark.parametrize("path", sorted(TUTORIALS.glob("0*.py")), ids=lambda p: p.name)
def test_tutorials_are_notebooks_in_percent_format(path):
    """Jupyter (jupytext) and VS Code open a script whose cells are marked `# %%` as a
    notebook: every tutorial has its imports, its steps and its entry point as cells."""
    lines = path.read_text().splitlines()
    cells = [i for i, line in enumerate(lines) if line.startswith("# %%")]
    assert len(cells) >= 3
    assert any(line.startswith(("import ", "from ")) for line in lines[cells[0]:cells[1]])
    assert any(line.startswith("if __name__") for line in lines[cells[-1]:])


def test_tutorial_05_a_golden_catches_a_gain_10_percent_off(tmp_path):
    module = runpy.run_path(str(TUTORIALS / "05_regression_tests.py"))
    result = module["main"](tmp_path)
    assert result["again"].passed and result["invariants"] == []
    broken = result["broken"]
    assert not broken.passed
    # before the push at t = 1 s the pendulum is on its plan, where a gain changes nothing
    assert 1.0 <= broken.first.first_time < 1.2
    assert "the run leaves its golden first at t = 1" in broken.report()
    assert "(theta)" in broken.report() or "(theta_dot)" in broken.report() or "(tau)" in broken.report()
    assert result["plot"].stat().st_size > 10_000
    assert "simulate_closed_loop(" in (TUTORIALS / "05_regression_tests.py").read_text()


def test_the_readmes_golden_test_records_then_passes_as_a_users_suite(tmp_path):
    """The README's golden test of Drake's pendulum, as a user's tests/test_pendulum.py:
    missing, recorded with --update-goldens (its folder created), then compared."""
    readme = (TUTORIALS.parent / "README.md").read_text()
    example = next(block for block in re.findall(r"```python\n(.*?)```", readme, re.S) if "golden(" in block)
    assert len(example.strip().splitlines()) <= 30
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_pendulum.py").write_text(example)
    (tmp_path / "pytest.ini").write_text("[pytest]\n")

    def pytest_run(*args):
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                              cwd=tmp_path, capture_output=True, text=True, timeout=600)

    missing = pytest_run()
    assert missing.returncode == 1 and "no golden at" in missing.stdout, missing.stdout[-3000:]
    recorded = pytest_run("--update-goldens")
    assert recorded.returncode == 0 and (tmp_path / "tests" / "goldens" / "pendulum_ci.npz").is_file()
    compared = pytest_run()
    assert compared.returncode == 0 and "1 compared (0 failed), 0 recorded" in compared.stdout
