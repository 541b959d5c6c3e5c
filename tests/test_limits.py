"""Absurd sizes are refused at once, with the value and the limit named; an override lifts them."""

import re
import signal
import tracemalloc

import pytest

from cofc_drake import limits
from cofc_drake.diagrams.cli import main
from cofc_drake.limits import SizeLimitError
from cofc_drake.perturbations import PulseDistribution
from cofc_drake.plants.variable_stiffness_joint import make_variable_stiffness_problem
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver


@pytest.fixture
def sixteen_gib(monkeypatch):
    """The memory limits as on a machine with 16 GiB available, whatever this one has."""
    monkeypatch.setattr(limits, "available_memory", lambda: 16 * 2**30)
    monkeypatch.delenv(limits.OVERRIDE_ENV, raising=False)


def _within(seconds: int, function, *args):
    """`function(*args)`, or a failure if it has not returned after `seconds` (a refusal that
    comes late is a hang here, not a slow test)."""
    def late(*_):
        raise TimeoutError(f"not refused within {seconds} s")

    previous = signal.signal(signal.SIGALRM, late)
    signal.alarm(seconds)
    try:
        return function(*args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("command, scenario, message", [
    (["vsa", "--horizon", "100000"], None,
     r"horizon=100000.0 needs about 23.3 GiB for a solve over 10,000,000 knots .* 16.0 GiB available"),
    (["ur10", "--cycles", "100000"], None,
     r"cycles=100000 needs about 10.6 TiB for a plan of 450,000,000 knots"),
    (["vsa", "--scenario", "{scenario}"], "run:\n  solver:\n    random_starts: 100000000\n",
     r"random_starts=100000000 exceeds the limit of 1,000"),
    (["sweep", "--case", "vsa", "--scenario", "{scenario}"], "run:\n  sweep:\n    count: 100000000\n",
     r"count=100000000 exceeds the limit of 10,000"),
    (["sweep", "--case", "vsa", "--runs", "100000000"], None,
     r"runs=100000000 exceeds the limit of 1,000,000"),
    (["table1", "--steps", "1000000000"], None, r"steps=1000000000 exceeds the limit of 100,000"),
])
def test_the_issues_absurd_sizes_are_refused_at_once(tmp_path, capsys, sixteen_gib, command, scenario,
                                                     message):
    if scenario is not None:
        (tmp_path / "s.yaml").write_text(scenario)
    argv = [part.replace("{scenario}", str(tmp_path / "s.yaml")) for part in command]
    assert _within(120, main, [*argv, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1, error
    assert limits.OVERRIDE_ENV in error
    assert re.search(message, error), error


def test_a_problem_that_fits_is_accepted_and_the_override_lifts_the_limit(sixteen_gib, monkeypatch):
    _, problem = make_variable_stiffness_problem(horizon=10.0)
    assert problem.num_knots == 1000
    with pytest.raises(SizeLimitError, match="horizon=100000.0"):
        make_variable_stiffness_problem(horizon=100000.0)
    with pytest.raises(SizeLimitError, match="random_starts=1001"):
        SolverOptions(random_starts=1001)
    assert SolverOptions(random_starts=1000).random_starts == 1000
    with pytest.raises(SizeLimitError, match="count=10001"):
        PulseDistribution(count=10001)
    monkeypatch.setenv(limits.OVERRIDE_ENV, "1")
    _, problem = make_variable_stiffness_problem(horizon=100000.0)
    assert problem.num_knots == 10**7
    assert PulseDistribution(count=10001).count == 10001


def test_the_memory_estimate_is_of_the_size_a_solve_takes():
    """The per-knot estimate against the default multi-start solve, measured with tracemalloc
    on the joint: within a factor 3 either way (it refuses what cannot fit, so it must be
    neither far above nor far below)."""
    _, problem = make_variable_stiffness_problem(horizon=10.0)
    options = SolverOptions(min_eigenvalue=3e-5, start_workers=1)
    solver = SuccessiveApproximationSolver(problem, options=options)
    solver.solve()  # compiled once, outside the measurement
    tracemalloc.start()
    solver.solve()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    estimate = limits.solve_bytes(problem.num_knots, 4, 1)
    assert estimate / 3 < peak < 3 * estimate, (peak, estimate)
