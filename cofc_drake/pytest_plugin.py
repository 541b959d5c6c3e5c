"""The pytest plugin of cofc-drake (registered by ``pip install``: ``pytest --help`` lists
``--update-goldens``).

The ``golden`` fixture compares a run with its golden file and fails with the report of
`cofc_drake.testing.compare_with_golden` (a plot of the two runs goes beside the test's
output); with ``--update-goldens`` it (re)records the golden instead, never silently:
the test is then reported as skipped, naming the file written. A golden recorded with
other versions gives a `VersionMismatchWarning`::

    def test_my_controller(golden):
        log = my_experiment.simulate("ci")
        golden(log, "tests/goldens/my_ci.npz")
"""

from __future__ import annotations

import pathlib

import pytest

from cofc_drake import testing


def pytest_addoption(parser):
    group = parser.getgroup("cofc-drake")
    group.addoption("--update-goldens", action="store_true", default=False,
                    help="re-record the golden runs of the tests that use the `golden` fixture")


@pytest.fixture
def golden(request, tmp_path):
    """``golden(log, path, *, tolerances=None, window=None, scenario_yaml=None)``."""
    update = request.config.getoption("--update-goldens")

    def check(log, path, *, tolerances=None, window=None, scenario_yaml=None):
        path = pathlib.Path(path)
        if update or not path.exists():
            if not update:
                pytest.fail(f"no golden at {path}; record it deliberately with --update-goldens")
            testing.record_golden(log, path, scenario_yaml=scenario_yaml)
            pytest.skip(f"recorded the golden {path}")
        comparison = testing.compare_with_golden(log, path, tolerances=tolerances, window=window)
        if not comparison.passed:
            plot = testing.plot_comparison(log, path, tmp_path / f"{path.stem}_comparison.png", comparison)
            pytest.fail(f"{comparison.report()}\n  plot: {plot}", pytrace=False)
        return comparison

    return check
