"""Cases: a plant brought in one small file, registered from outside the package, run by
every job from the command line; the case contract's errors."""

import dataclasses
import json
import os
import pathlib
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from pydrake.examples import PendulumPlant

from cofc_drake import (
    Case,
    Experiment,
    RunOptions,
    SolverOptions,
    make_pendulum_swing_up_problem,
    register_case,
    unregister_case,
)
from cofc_drake.diagrams.cartpole import CartPoleCase, CartPoleScenario
from cofc_drake.diagrams.cli import main
from cofc_drake.experiment import ENTRY_POINT_GROUP, cases, override_scenario, with_changes
from cofc_drake.perturbations import Pulse

REPO = pathlib.Path(__file__).resolve().parents[1]
QUICK_SOLVER = SolverOptions(max_iterations=40, starts=["zero"], random_starts=0)


@dataclasses.dataclass
class PendulumScenario:
    horizon: float = 2.0
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        solver=SolverOptions(max_iterations=40, starts=["zero"], random_starts=0),
        perturbations=[Pulse(0.5, 0.6, [0.5])]))


class PendulumCase(Case):
    """Drake's pendulum, a case written in a test."""

    name = "test_pendulum"
    scenario_type = PendulumScenario
    success_threshold = 0.5

    def problems(self, scenario):
        return {"swing_up": make_pendulum_swing_up_problem(torque_limit=3.0, horizon=scenario.horizon,
                                                           time_step=0.02)}

    def plant(self, scenario):
        return PendulumPlant()

    def task_error(self, experiment, log):
        return float(np.linalg.norm(log.final_state - [np.pi, 0.0]))


@pytest.fixture
def registered_pendulum():
    register_case(PendulumCase)
    yield PendulumCase
    unregister_case(PendulumCase.name)


def test_a_case_registered_at_run_time_gets_the_report_job(tmp_path, registered_pendulum, capsys):
    out = tmp_path / "pendulum"
    assert main(["test_pendulum", "--out", str(out), "--quiet", "--no-replay",
                 "--controllers", "feedforward", "ci"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["experiment"] == "test_pendulum" and set(results["responses"]) == {"feedforward", "ci"}
    solution = results["solver"]["swing_up"]
    assert solution["iterations"] <= 40 and np.isfinite(solution["cost"])
    # the default cost is the problem's own along the run: CI under the pulse stays near the plan
    assert results["responses"]["ci"]["normalized"] < results["responses"]["feedforward"]["normalized"]
    assert (out / "test_pendulum.png").stat().st_size > 20_000
    printed = capsys.readouterr().out
    assert "normalised" in printed and "solver swing_up: " in printed  # the default table and solve lines


def test_a_case_is_a_command_with_help_naming_its_scenario(registered_pendulum, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["test_pendulum", "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps its lines
    assert "PendulumScenario" in text and "--scenario-text" in text and "--max-iterations" in text
    assert "Drake's pendulum, a case written in a test." in text


PLUGIN = '''
import dataclasses

import numpy as np
from pydrake.examples import PendulumPlant

from cofc_drake import Case, RunOptions, SolverOptions, make_pendulum_swing_up_problem


@dataclasses.dataclass
class PluginScenario:
    horizon: float = 2.0
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        solver=SolverOptions(max_iterations=30, starts=["zero"], random_starts=0)))


class PluginCase(Case):
    """A pendulum from an installed distribution."""

    name = "plugin_pendulum"
    scenario_type = PluginScenario

    def problems(self, scenario):
        return {"swing_up": make_pendulum_swing_up_problem(torque_limit=3.0, horizon=scenario.horizon,
                                                           time_step=0.02)}

    def plant(self, scenario):
        return PendulumPlant()

    def task_error(self, experiment, log):
        return float(abs(log.final_state[0] - np.pi))
'''


def test_an_entry_point_of_another_distribution_adds_a_case_to_the_cli(tmp_path):
    """A distribution on sys.path (its dist-info with an entry point) that the package
    never heard of: its case runs from ``cofc-drake``; a broken entry point beside it is
    a warning, not an outage."""
    site = tmp_path / "site"
    (site / "plugin_pendulum").mkdir(parents=True)
    (site / "plugin_pendulum" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    info = site / "plugin_pendulum-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: plugin-pendulum\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nplugin_pendulum = plugin_pendulum:PluginCase\n"
        "broken = plugin_pendulum:Missing\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "cofc_drake.diagrams.cli", "plugin_pendulum", "--out",
                           str(out), "--quiet", "--no-replay", "--no-reference", "--controllers", "ci"],
                          env=env, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "broken" in done.stderr and "does not load" in done.stderr  # named, and the job ran
    results = json.loads((out / "results.json").read_text())
    assert results["experiment"] == "plugin_pendulum" and set(results["responses"]) == {"ci"}


def test_the_cart_pole_runs_through_report_sweep_and_table1(tmp_path):
    assert main(["cartpole", "--out", str(tmp_path / "report"), "--quiet", "--no-replay", "--no-reference",
                 "--max-iterations", "60"]) == 0
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    responses = results["responses"]
    assert set(responses) == set(CartPoleCase.default_controllers)
    # measured: the pulse leaves feed-forward 1 rad off upright; CI ends within 0.06
    assert responses["ci"]["task_error"] < 0.5 * responses["feedforward"]["task_error"]
    assert all(entry["bound_violations"] == 0 for entry in responses.values())
    assert main(["sweep", "--case", "cartpole", "--runs", "2", "--controllers", "ci", "--out",
                 str(tmp_path / "sweep"), "--quiet", "--max-iterations", "60", "--workers", "1"]) == 0
    assert len((tmp_path / "sweep" / "runs.jsonl").read_text().splitlines()) == 2
    assert main(["table1", "--case", "cartpole", "--steps", "1", "--quick", "--out", str(tmp_path / "table1"),
                 "--quiet"]) == 0
    table = json.loads((tmp_path / "table1" / "table1.json").read_text())
    assert set(table["cases"]) == {"cartpole"} and set(table["closed_loop"]["cartpole"])


def test_the_cart_pole_is_one_small_file():
    lines = (REPO / "diagrams" / "cartpole.py").read_text().splitlines()
    assert len(lines) <= 80
    entry = [line for line in (REPO / "pyproject.toml").read_text().splitlines() if "CartPoleCase" in line]
    assert entry == ['cartpole = "cofc_drake.diagrams.cartpole:CartPoleCase"']


def test_the_registry_holds_the_projects_cases_and_refuses_a_second_of_a_name():
    assert {"vsa", "ur10", "cartpole"} <= set(cases())

    class Impostor(CartPoleCase):
        pass

    with pytest.raises(ValueError, match="'cartpole' is registered already"):
        register_case(Impostor)
    with pytest.raises(TypeError, match="Case subclass"):
        register_case(object)


def test_table1_by_default_runs_the_papers_cases_only():
    assert {name for name, case in cases().items() if case.in_table1} == {"vsa", "ur10"}


def test_a_case_that_says_too_little_is_refused_naming_what_it_lacks():
    @dataclasses.dataclass
    class NoRun:
        horizon: float = 1.0

    class Bare(Case):
        name = "bare"
        scenario_type = PendulumScenario

    with pytest.raises(TypeError, match="must implement plant"):
        Experiment(Bare())

    class WithoutRun(PendulumCase):
        name = "without_run"
        scenario_type = NoRun

    with pytest.raises(TypeError, match="field 'run: RunOptions'"):
        Experiment(WithoutRun())

    class BadName(PendulumCase):
        name = "not a name"

    with pytest.raises(TypeError, match="identifier"):
        register_case(BadName)
    with pytest.raises(TypeError, match="needs a PendulumScenario"):
        Experiment(PendulumCase(), CartPoleScenario())


def test_scenario_text_merges_nested_fields_and_names_a_bad_one():
    scenario = override_scenario(CartPoleScenario(), "{horizon: 2.0, run: {solver: {max_iterations: 7}}}")
    assert scenario.horizon == 2.0 and scenario.run.solver.max_iterations == 7
    assert scenario.run.perturbations == CartPoleScenario().run.perturbations  # merged, not replaced
    with pytest.raises(ValueError, match="--scenario-text.*nosuch"):
        override_scenario(CartPoleScenario(), "{nosuch: 1}")
    with pytest.raises(ValueError, match="--scenario-text: .*mapping"):
        override_scenario(CartPoleScenario(), "[1, 2]")


def test_replace_keeps_what_a_change_leaves_valid(tmp_path):
    experiment = Experiment(PendulumCase())
    experiment.solve(check=False)
    plan = experiment.plan
    baseline = experiment.baseline_cost()
    pulsed = experiment.replace(perturbations=[Pulse(0.2, 0.3, [0.1])])
    assert pulsed.plan is plan and pulsed.baseline_cost() == baseline
    assert pulsed.scenario.run.perturbations[0].start == 0.2  # a run field goes into scenario.run
    other_solver = experiment.replace(solver=dataclasses.replace(experiment.run.solver, min_eigenvalue=1e-3))
    assert other_solver.plan is not plan and other_solver.plan.solver.min_eigenvalue == 1e-3
    with pytest.raises(ValueError, match="horizon define the problems"):
        experiment.replace(horizon=3.0)
    with pytest.raises(ValueError, match="no field nosuch"):
        experiment.replace(nosuch=1)
    assert with_changes(PendulumScenario(), horizon=3.0).horizon == 3.0


def test_an_experiment_pickles_with_its_case_and_gives_the_same_run():
    experiment = Experiment(PendulumCase())
    experiment.solve(check=False)
    copy = pickle.loads(pickle.dumps(experiment))
    assert type(copy.case) is PendulumCase and copy.key() == experiment.key()
    np.testing.assert_array_equal(copy.simulate("ci").x, experiment.simulate("ci").x)
