"""The pytest plugin of cofc-drake (registered by ``pip install``: ``pytest --help`` lists
``--update-goldens``).

The ``golden`` fixture compares a run with its golden file and fails with the report of
`cofc_drake.testing.compare_with_golden` (a plot of the two runs goes beside the test's
output); with ``--update-goldens`` it (re)records the golden instead of comparing, never
silently: the end of the session lists every golden written (a test may record several).
A golden recorded with other versions gives a `VersionMismatchWarning`::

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


_RECORDED = pytest.StashKey[list]()


def pytest_configure(config):
    config.stash[_RECORDED] = []


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    recorded = config.stash.get(_RECORDED, [])
    if recorded:
        terminalreporter.section("cofc-drake: goldens recorded (--update-goldens)")
        for nodeid, path in recorded:
            terminalreporter.line(f"recorded the golden {path}  ({nodeid})")


@pytest.fixture
def golden(request, tmp_path):
    """``golden(log, path, *, tolerances=None, window=None, scenario_yaml=None, every=1)``:
    `every` and `scenario_yaml` are what a (re)recording writes (`testing.record_golden`)."""
    update = request.config.getoption("--update-goldens")

    def check(log, path, *, tolerances=None, window=None, scenario_yaml=None, every=1):
        path = pathlib.Path(path)
        if update or not path.exists():
            if not update:
                pytest.fail(f"no golden at {path}; record it deliberately with --update-goldens")
            testing.record_golden(log, path, scenario_yaml=scenario_yaml, every=every)
            request.config.stash[_RECORDED].append((request.node.nodeid, str(path)))
            return None
        comparison = testing.compare_with_golden(log, path, tolerances=tolerances, window=window)
        if not comparison.passed:
            plot = testing.plot_comparison(log, path, tmp_path / f"{path.stem}_comparison.png", comparison)
            pytest.fail(f"{comparison.report()}\n  plot: {plot}", pytrace=False)
        return comparison

    return check
