"""Shared fixtures: the case study solved once per test session, and its Fig. 2 runs."""

import dataclasses

import numpy as np
import pytest
from cofc_drake.diagrams.vsa_case_study import VsaExperiment, VsaScenario


def vsa_experiment_for(scenario: VsaScenario, **changes) -> VsaExperiment:
    """A solved case study with scenario fields changed (``max_iterations`` goes to the solver)."""
    if "max_iterations" in changes:
        changes["solver"] = dataclasses.replace(scenario.solver, max_iterations=changes.pop("max_iterations"))
    experiment = VsaExperiment(dataclasses.replace(scenario, **changes))
    experiment.solve(check=False)
    return experiment


@pytest.fixture(scope="session")
def vsa_scenario() -> VsaScenario:
    return VsaScenario()


@pytest.fixture(scope="session")
def vsa_experiment(vsa_scenario) -> VsaExperiment:
    """The full 10 s case study solved with the default solver options."""
    return vsa_experiment_for(vsa_scenario)


@pytest.fixture(scope="session")
def vsa_solved(vsa_experiment):
    """(problem, solution) of the full case study."""
    return vsa_experiment.problem, vsa_experiment.solution


@pytest.fixture(scope="session")
def vsa_responses(vsa_experiment):
    """All six Fig. 2 responses, run once: {name: RunLog}."""
    logs = {name: vsa_experiment.simulate(name) for name in vsa_experiment.default_controllers}
    logs.update(vsa_experiment.extra_responses())
    return logs


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


# CI runs are repeatable: hypothesis draws the same examples every time there.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
if __import__("os").environ.get("CI") == "true":
    settings.load_profile("ci")
