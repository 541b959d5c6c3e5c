"""Shared fixtures: the case-study problem, solved once per test session."""

from __future__ import annotations

import numpy as np
import pytest
from cofc_drake.diagrams.vsa_case_study import VsaCaseStudyConfig, run_vsa_case_study, solve_vsa


@pytest.fixture(scope="session")
def vsa_config() -> VsaCaseStudyConfig:
    return VsaCaseStudyConfig()


@pytest.fixture(scope="session")
def vsa_solved(vsa_config):
    """(problem, solution) of the full 10 s case study with the default solver options."""
    return solve_vsa(vsa_config)


@pytest.fixture(scope="session")
def vsa_case_study(vsa_config, vsa_solved):
    """All six Fig. 2 responses, run once."""
    _, solution = vsa_solved
    return run_vsa_case_study(vsa_config, solution=solution)


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


# CI runs are repeatable: hypothesis draws the same examples every time there.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
if __import__("os").environ.get("CI") == "true":
    settings.load_profile("ci")
