"""Bad arguments and bad files: a clear error that names the value, or a reported re-solve."""

import dataclasses
import io
import json
import warnings
import zipfile

import numpy as np
import pytest
from numpy.lib import format as npy_format
from pydrake.examples import PendulumPlant

from cofc_drake import plan_cache
from cofc_drake import solution as solution_module
from cofc_drake.controllers import (
    ConstrainedFeedbackController,
    ControllerOptions,
    GatedLinearFeedbackController,
    RealTimeIterationController,
    UpdatedConstrainedFeedbackController,
)
from cofc_drake.diagrams.ur10_experiment import ModelErrorDistribution, Ur10Scenario
from cofc_drake.diagrams.vsa_case_study import VsaScenario
from cofc_drake.jobs import appendix, table1
from cofc_drake.perturbations import Pulse, PulseDistribution, make_pulse_source
from cofc_drake.plan_cache import PlanCache, StaleCacheWarning
from cofc_drake.plants.variable_stiffness_joint import (
    VariableStiffnessJointParams,
    make_variable_stiffness_problem,
)
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import BoxQP
from cofc_drake.solution import Solution
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver
from cofc_drake.solvers.starts import inputs_for


@pytest.fixture(scope="module")
def solved():
    plant, problem = make_variable_stiffness_problem(horizon=0.5)
    options = SolverOptions(max_iterations=20, min_eigenvalue=3e-5, starts=["zero"], random_starts=0)
    return plant, problem, SuccessiveApproximationSolver(problem, options=options).solve()


BAD_OPTIONS = [
    ({"min_eigenvalue": 0.0}, "min_eigenvalue"),
    ({"max_iterations": 2.5}, "max_iterations=2.5"),
    ({"coarse_iterations": True}, "coarse_iterations=True"),
    ({"initial_regularization": 1e13}, "initial_regularization=10000000000000.0 exceeds"),
    ({"min_regularization": 1e13}, "min_regularization=10000000000000.0 exceeds"),
    ({"start_workers": -1}, "start_workers=-1"),
    ({"screen_iterations": 1.5}, "screen_iterations=1.5"),
    ({"refined_starts": 0}, "refined_starts=0"),
    ({"abandon_ratio": 1.0}, "abandon_ratio=1.0"),
    ({"abandon_ratio": float("inf")}, "abandon_ratio=inf"),
    ({"rounding_tolerance": -1e-12}, "rounding_tolerance=-1e-12"),
    ({"rounding_tolerance": float("nan")}, "rounding_tolerance=nan"),
]


@pytest.mark.parametrize("changes, named", BAD_OPTIONS)
def test_bad_solver_options_name_the_value(changes, named):
    with pytest.raises(ValueError, match=named):
        SolverOptions(**changes)


def test_bad_problem_arguments_name_the_value(solved):
    plant, problem, _ = solved
    with pytest.raises(ValueError, match="time_step='abc'"):
        make_variable_stiffness_problem(time_step="abc")
    with pytest.raises(ValueError, match=r"horizon=1000000000.0 .* 100,000,000,000 knots"):
        make_variable_stiffness_problem(horizon=1e9)
    common = dict(x0=problem.x0, horizon=0.5, time_step=0.01, u_min=[0.0], u_max=[1.0])
    with pytest.raises(ValueError, match="input_port=3"):
        OptimalControlProblem(plant, input_port=3, **common)
    with pytest.raises(ValueError, match="context must be a Context of the problem's system"):
        OptimalControlProblem(plant, input_port="actuator_position",
                              context=PendulumPlant().CreateDefaultContext(), **common)
    with pytest.raises(ValueError, match="returned 2 values at knot 0, the problem has 1 inputs"):
        inputs_for(problem, lambda t, x: [0.0, 1.0])
    with pytest.raises(ValueError, match=r"amplitude=\[1.0, 2.0\] has 2 entries, the perturbation port 3"):
        make_pulse_source([Pulse(0.0, 1.0, [1.0, 2.0])], 3)


def test_controllers_refuse_a_solution_that_does_not_fit(solved):
    _, problem, solution = solved
    with pytest.raises(ValueError, match=r"hessian\[\d+\] is not positive definite"):
        ConstrainedFeedbackController(dataclasses.replace(solution, hessian=-solution.hessian))
    with pytest.raises(ValueError, match="tolerance=nan"):
        GatedLinearFeedbackController(solution, tolerance=float("nan"))
    _, other_grid = make_variable_stiffness_problem(horizon=1.0, time_step=0.02)
    unmarked = dataclasses.replace(solution, problem_fingerprint="")
    with pytest.raises(ValueError, match="time step 0.01, the problem 0.02"):
        RealTimeIterationController(other_grid, solution=unmarked)
    _, longer = make_variable_stiffness_problem(horizon=1.0)
    with pytest.raises(ValueError, match="50 knots, the problem 100"):
        UpdatedConstrainedFeedbackController(longer, solution=unmarked)
    with pytest.raises(ValueError, match="regularization=-1"):
        RealTimeIterationController(problem, solution=solution, regularization=-1.0)


def test_a_file_that_is_no_solution_is_named(tmp_path, solved, monkeypatch):
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="notes.npz is not a readable cofc-drake solution file"):
        Solution.load(text)
    _, _, solution = solved
    path = solution.save(tmp_path / "plan.npz")
    monkeypatch.setattr(solution_module, "MAX_FILE_BYTES", 1000)
    with pytest.raises(ValueError, match="would inflate to"):
        Solution.load(path)


@pytest.mark.parametrize("spoil", ["huge_header", "missing_key", "list_metadata", "text_cost", "no_meta",
                                   "object_array"])
def test_a_spoiled_solution_file_is_named_with_its_fault(tmp_path, solved, spoil):
    _, _, solution = solved
    path = solution.save(tmp_path / "plan.npz")
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    meta = json.loads(str(arrays["meta"]))
    if spoil == "missing_key":
        del meta["iterations"]
    if spoil == "list_metadata":
        meta = [1, 2]
    if spoil == "text_cost":
        meta["cost"] = "cheap"
    arrays["meta"] = np.array(json.dumps(meta))
    if spoil == "no_meta":
        del arrays["meta"]
    if spoil == "object_array":
        arrays["x"] = np.array([{"a": 1}], dtype=object)
    np.savez(path, **arrays)
    if spoil == "huge_header":
        _claim_a_huge_array(path, "R")
    expected = {"huge_header": r"shape \(1000000000000, 1\).*above", "missing_key": "no 'iterations'",
                "list_metadata": "metadata is a list", "text_cost": "cheap", "no_meta": "no JSON metadata",
                "object_array": "holds Python objects"}[spoil]
    unreadable = "plan.npz is not a readable cofc-drake solution file"
    with pytest.raises(ValueError, match=rf"{unreadable}: .*{expected}"):
        Solution.load(path)


def _entry(path, meta, u):
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), u=u, cost_history=np.zeros(1))


def _claim_a_huge_array(path, member: str) -> None:
    """Rewrites `member` of the archive at `path` as a .npy whose header claims (1e12, 1)
    float64 (7.3 TiB) while holding a few bytes: the file stays small."""
    with zipfile.ZipFile(path) as archive:
        members = {info.filename: archive.read(info) for info in archive.infolist()}
    header = io.BytesIO()
    npy_format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 1)})
    members[f"{member}.npy"] = npy_format.magic(1, 0) + header.getvalue()[8:] + bytes(64)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)


@pytest.mark.parametrize("spoil", ["nan_inputs", "missing_key", "list_metadata", "wrong_shape", "inflating",
                                   "huge_header"])
def test_a_spoiled_cache_entry_is_reported_and_solved_again(tmp_path, solved, spoil, monkeypatch):
    _, problem, solution = solved
    solver = SuccessiveApproximationSolver(problem, options=SolverOptions(
        max_iterations=5, min_eigenvalue=3e-5, starts=["zero"], random_starts=0))
    cache = PlanCache(tmp_path)
    meta = {"format_version": 1, "fingerprint": problem.fingerprint(), "cost": 1.0, "iterations": 1,
            "status": "converged", "regularization": 0.0, "seconds": 0.0}
    u = solution.u.copy()
    if spoil == "nan_inputs":
        u[3] = np.nan
    if spoil == "missing_key":
        del meta["cost"]
    if spoil == "list_metadata":
        meta = [1, 2]
    if spoil == "wrong_shape":
        u = np.zeros((7, 3))
    if spoil == "inflating":
        monkeypatch.setattr(plan_cache, "MAX_ENTRY_BYTES", 100)
    _entry(tmp_path / "plan.npz", meta, u)
    if spoil == "huge_header":
        _claim_a_huge_array(tmp_path / "plan.npz", "u")
        assert (tmp_path / "plan.npz").stat().st_size < 2048
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, cached = cache.get_or_solve("plan", solver)
    assert not cached and np.all(np.isfinite(result.u))
    assert any(issubclass(w.category, StaleCacheWarning) and "plan.npz" in str(w.message) for w in caught)
    assert cache.stale == [tmp_path / "plan.npz"]


def test_scenario_values_are_checked_where_they_are_made():
    with pytest.raises(ValueError, match="seed=-1"):
        ModelErrorDistribution(seed=-1)
    with pytest.raises(ValueError, match="cycles=0"):
        Ur10Scenario(cycles=0)
    with pytest.raises(ValueError, match="cii_mode='fast'"):
        dataclasses.replace(Ur10Scenario().run.controllers, cii_mode="fast")


OPTION_TYPES = [SolverOptions, ControllerOptions, PulseDistribution, Pulse, VariableStiffnessJointParams,
                ModelErrorDistribution, VsaScenario, Ur10Scenario]


def _wrong_values(default):
    """Values of the wrong kind for a field whose default is `default`."""
    if isinstance(default, bool):
        return [1, "yes", None]
    if isinstance(default, int):
        return [2.5, True, float("nan"), "3", None]
    if isinstance(default, float):
        return [True, float("nan"), float("inf"), "0.1", [1.0], None]
    if isinstance(default, str):
        return [3, None]
    if isinstance(default, list):
        return [3.0, "abc", None, [object()]]
    return [3.0, "abc", None]  # a nested section


@pytest.mark.parametrize("cls", OPTION_TYPES, ids=lambda cls: cls.__name__)
def test_every_option_field_refuses_a_value_of_the_wrong_kind_by_name(cls):
    """Options and scenario sections check each field against its annotation: a bool for a
    number, a NaN, a string, a list for a number or a number for a section is a ValueError
    naming the field and the value (not accepted, and not a TypeError from deep inside)."""
    accepted = []
    for field in dataclasses.fields(cls):
        for value in _wrong_values(getattr(cls(), field.name)):
            try:
                cls(**{field.name: value})
            except ValueError as error:
                assert f"{field.name}={value!r}" in str(error), str(error)
            else:
                accepted.append(f"{field.name}={value!r}")
    assert not accepted, f"{cls.__name__} accepted {accepted}"


def test_fractional_window_lengths_are_refused_not_truncated(solved):
    _, problem, solution = solved
    with pytest.raises(ValueError, match="horizon_knots=2.5"):
        RealTimeIterationController(problem, solution=solution, horizon_knots=2.5)
    with pytest.raises(ValueError, match="max_horizon_knots=2.5"):
        UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=2.5)
    with pytest.raises(ValueError, match="rti_horizon_knots=2.5"):
        ControllerOptions(rti_horizon_knots=2.5)
    with pytest.raises(ValueError, match="num_variables=2.5"):
        BoxQP(2.5)


def test_the_jobs_and_the_solver_front_name_bad_arguments(solved):
    _, problem, solution = solved
    with pytest.raises(ValueError, match="problem must be an OptimalControlProblem, got str"):
        SuccessiveApproximationSolver("problem")
    with pytest.raises(ValueError, match="options must be SolverOptions"):
        SuccessiveApproximationSolver(problem, options={"max_iterations": 3})
    with pytest.raises(ValueError, match="size=0"):
        make_pulse_source([], 0)
    with pytest.raises(ValueError, match=r"horizons=\[0, 5\]"):
        table1.measure(problem, solution, [0, 5])
    with pytest.raises(ValueError, match=r"knots must lie in \[0, 50\), got \[70\]"):
        appendix.measure(problem, solution, SolverOptions(), knots=(3, 70))


@pytest.mark.parametrize("changes, named", [({"cii_worker": "gpu"}, "cii_worker='gpu'"),
                                            ({"cii_mode": "fast"}, "cii_mode")])
def test_bad_controller_options_name_the_value(changes, named):
    with pytest.raises(ValueError, match=named):
        ControllerOptions(**changes)


def test_a_state_validity_is_callable_and_holds_at_x0(solved):
    _, problem, _ = solved
    with pytest.raises(ValueError, match="state_validity must be callable as valid"):
        OptimalControlProblem(problem.system, x0=problem.x0, horizon=1.0, time_step=0.01, u_min=[0.0],
                              u_max=[1.0], terminal_cost=problem.terminal_cost,
                              input_port="actuator_position", state_validity="z < 1.5")
    unmodelled = r"x0=\[0.0, 0.0, 2.5, 0.0\] is a state where the model does not hold"
    with pytest.raises(ValueError, match=unmodelled):
        make_variable_stiffness_problem(x0=(0.0, 0.0, 2.5, 0.0))
    assert problem.tail(10, problem.x0).state_validity is problem.state_validity
    assert problem.with_time_step(0.05).state_validity is problem.state_validity
