"""Golden runs, invariant checks and the pytest plugin (`cofc_drake.testing`)."""

import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake import testing
from cofc_drake.controllers import ConstrainedFeedbackController
from cofc_drake.diagrams.vsa_case_study import make_vsa_diagram
from cofc_drake.experiment import run_diagram


@pytest.fixture(scope="module")
def short(vsa_scenario):
    return vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60)


def ci_run(experiment, gain_scale: float = 1.0):
    """CI on the perturbed joint, its feedback gain G scaled by `gain_scale`."""
    solution = experiment.solution
    if gain_scale != 1.0:
        solution = dataclasses.replace(solution, feedback_gain=gain_scale * solution.feedback_gain)
    if gain_scale == 1.0:
        return experiment.simulate("ci")
    diagram = make_vsa_diagram(experiment.scenario, controller=ConstrainedFeedbackController(solution))
    plant = diagram.GetSubsystemByName("plant")
    return run_diagram(diagram, controller="ci", duration=experiment.duration,
                       simulator_config=experiment.scenario.simulator,
                       set_initial_state=lambda context: plant.GetMyMutableContextFromRoot(context)
                       .SetContinuousState(experiment.problem.x0))


def test_a_changed_gain_is_caught_and_the_report_names_signal_and_time(short, tmp_path):
    path = testing.record_golden(ci_run(short), tmp_path / "ci.npz", scenario_yaml="horizon: 2.0\n")
    same = testing.compare_with_golden(ci_run(short), path)
    assert same.passed, same.report()
    changed = ci_run(short, gain_scale=1.05)
    result = testing.compare_with_golden(changed, path)
    assert not result.passed
    first = result.first
    # the gain acts only where the state is off the plan: not at t = 0
    assert first.signal in ("u", "x") and 0.0 < first.first_time <= short.duration
    report = result.report()
    assert f"first at t = {first.first_time:.6g} s" in report and f"{first.signal}[{first.element}]" in report
    # a window that ends before that time sees no difference
    h = short.problem.time_step
    assert testing.compare_with_golden(changed, path, window=(0.0, first.first_time - 0.5 * h)).passed
    plot = testing.plot_comparison(changed, path, tmp_path / "cmp.png", result)
    assert plot.stat().st_size > 10_000
    assert testing.load_golden(path).scenario == "horizon: 2.0\n"


def test_a_golden_of_other_versions_warns(short, tmp_path):
    log = ci_run(short)
    path = testing.record_golden(log, tmp_path / "ci.npz")
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    meta = json.loads(str(arrays["meta"]))
    meta["versions"]["drake"] = "0.0.1"
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez_compressed(path, **arrays)
    with pytest.warns(testing.VersionMismatchWarning, match=r"drake 0\.0\.1 ->"):
        result = testing.compare_with_golden(log, path)
    assert result.passed and "drake" in result.version_changes
    with pytest.raises(ValueError, match="is not a cofc-drake golden run"):
        testing.load_golden(tmp_path / "missing.npz")


def test_the_same_scenario_gives_a_bit_identical_run_in_another_process(short, tmp_path):
    """Determinism: deterministic mode, same scenario and seed -> the same bits, in one
    process and in a fresh one (real-time mode is not deterministic: wall-clock deadlines)."""
    first, second = ci_run(short), ci_run(short)
    np.testing.assert_array_equal(first.x, second.x)
    path = testing.record_golden(first, tmp_path / "ci.npz")
    script = (
        "import sys, numpy as np; sys.path.insert(0, sys.argv[2]);"
        "from conftest import vsa_experiment_for; from cofc_drake.diagrams.vsa_case_study import VsaScenario;"
        "from cofc_drake import testing;"
        "e = vsa_experiment_for(VsaScenario(), horizon=2.0, max_iterations=60);"
        "g = testing.load_golden(sys.argv[1]); log = e.simulate('ci');"
        "print(int(np.array_equal(log.x, g.signals['x']) and np.array_equal(log.u, g.signals['u'])))")
    tests = str(pathlib.Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", script, str(path), tests], capture_output=True, text=True,
                         timeout=300)
    assert out.stdout.strip().endswith("1"), out.stderr[-2000:]


def test_invariants_name_what_fails(short):
    log = ci_run(short)
    p = short.problem
    assert testing.check_invariants(log, u_min=p.u_min, u_max=p.u_max, max_fallbacks=0, max_deadline_misses=0,
                                    problem=p, plan_cost=short.solution.cost, max_cost_factor=100.0) == []
    failures = testing.check_invariants(log, u_min=p.u_min, u_max=0.5 * p.u_max, problem=p,
                                        plan_cost=short.solution.cost, max_cost_factor=1.0,
                                        terminal_target=np.zeros(4), max_terminal_error=1e-9)
    assert any("outside their bounds" in f for f in failures)
    assert any("x the plan's" in f for f in failures) and any("terminal error" in f for f in failures)
    # NaN entries of the target are free: only the first state is held to its end value
    end = log.final_state if log.final_state is not None else log.x[-1]
    loose = np.r_[end[0], np.full(len(end) - 1, np.nan)]
    assert testing.check_invariants(log, terminal_target=loose, max_terminal_error=1e-12) == []
    assert testing.check_invariants(log, terminal_target=loose + 1.0, max_terminal_error=0.5) != []
    with pytest.raises(ValueError, match="all NaN"):
        testing.check_invariants(log, terminal_target=np.full(len(end), np.nan), max_terminal_error=0.1)
    with pytest.raises(ValueError, match="max_terminal_error needs terminal_target"):
        testing.check_invariants(log, max_terminal_error=0.1)
    with pytest.raises(ValueError, match="max_cost_factor=2.0 needs problem and plan_cost"):
        testing.check_invariants(log, max_cost_factor=2.0)


def test_a_decimated_golden_is_smaller_and_still_catches_the_change(short, tmp_path):
    """``every=10`` keeps every tenth sample and the last; the comparison checks those, so
    the changed gain is still caught, placed within ten samples of where the full golden
    places it; a run of another length is refused by name."""
    log = ci_run(short)
    full = testing.record_golden(log, tmp_path / "full.npz")
    sparse = testing.record_golden(log, tmp_path / "sparse.npz", every=10)
    golden = testing.load_golden(sparse)
    assert golden.every == 10 and golden.samples == len(log.t) and golden.t[-1] == log.t[-1]
    assert len(golden.t) == len(range(0, len(log.t), 10)) + (0 if (len(log.t) - 1) % 10 == 0 else 1)
    assert sparse.stat().st_size < 0.3 * full.stat().st_size
    assert testing.compare_with_golden(log, sparse).passed
    changed = ci_run(short, gain_scale=1.05)
    exact = testing.compare_with_golden(changed, full).first.first_time
    coarse = testing.compare_with_golden(changed, sparse).first.first_time
    assert exact <= coarse <= exact + 10 * short.problem.time_step + 1e-9
    shorter = dataclasses.replace(log, t=log.t[:-1], x=log.x[:-1], u=log.u[:-1], status=log.status[:-1])
    with pytest.raises(ValueError, match="not the same run"):
        testing.compare_with_golden(shorter, sparse)
    with pytest.raises(ValueError, match="every=0"):
        testing.record_golden(log, tmp_path / "bad.npz", every=0)


def test_safety_limits_hold_until_a_time_or_name_the_first_trip(short):
    log = ci_run(short)
    reach = np.max(np.abs(log.x), axis=0)
    assert testing.check_invariants(log, x_min=-2 * reach, x_max=2 * reach) == []
    tight = reach.copy()
    tight[1] = 0.5 * reach[1]
    k = int(np.argmax(np.abs(log.x[:, 1]) > tight[1]))
    failures = testing.check_invariants(log, x_min=-tight, x_max=tight)
    assert len(failures) == 1 and f"first at t = {log.t[k]:g} s: x[1]" in failures[0]
    # the same limits, required only before the first trip, hold
    assert testing.check_invariants(log, x_min=-tight, x_max=tight, limits_until=log.t[k]) == []
    with pytest.raises(ValueError, match="limits_until=1.0 needs x_min and x_max"):
        testing.check_invariants(log, limits_until=1.0)
    with pytest.raises(ValueError, match="not limits"):
        testing.check_invariants(log, x_min=tight, x_max=-tight)


def test_the_plugin_is_registered_and_records_only_when_asked(tmp_path):
    help_text = subprocess.run([sys.executable, "-m", "pytest", "--help"], capture_output=True, text=True,
                               timeout=120).stdout
    assert "--update-goldens" in help_text
    (tmp_path / "test_user.py").write_text(
        "import numpy as np\n"
        "from cofc_drake.experiment import RunLog\n"
        "def make(offset):\n"
        "    t = np.arange(5) * 0.1\n"
        "    return RunLog('ci', t=t, x=np.c_[t, t] + offset, u=np.zeros((5, 1)), status=np.zeros((5, 6)),"
        " wall_seconds=0.0)\n"
        "def test_run(golden, request):\n"
        "    golden(make(float(request.config.getoption('--offset'))), 'g.npz')\n")
    (tmp_path / "conftest.py").write_text(
        "def pytest_addoption(parser):\n    parser.addoption('--offset', default='0')\n")

    def pytest(*args):
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)

    missing = pytest()
    assert missing.returncode != 0 and "record it deliberately with --update-goldens" in missing.stdout
    recorded = pytest("--update-goldens")
    assert recorded.returncode == 0 and "recorded the golden" in recorded.stdout
    assert pytest().returncode == 0
    moved = pytest("--offset", "0.5")
    assert moved.returncode != 0 and "the run leaves its golden first at t = 0 s, in x[0]" in moved.stdout
