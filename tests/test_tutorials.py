"""The tutorials run (shortened) so they cannot rot: as scripts, in this process, and as
notebooks, opened with jupytext and executed cell by cell in a Jupyter kernel by nbclient."""

import pathlib
import re
import runpy
import subprocess
import sys

import jupytext
import nbclient
import nbformat
import numpy as np
import pytest

from cofc_drake.experiment import load_scenario, scenario_dict

TUTORIALS = pathlib.Path(__file__).resolve().parents[1] / "tutorials"
QUICK_ACROBOT = "{run: {solver: {max_iterations: 60, starts: [zero], random_starts: 0}}}"
# each tutorial with the options of its shortened run
SHORT = {
    "01_variable_stiffness_joint.py": ["--horizon", "2"],
    "02_ur10_reaching.py": ["--time-step", "0.01"],
    "03_bring_your_own_plant.py": [],
    "04_acrobot_experiment.py": ["--runs", "2", "--scenario-text", QUICK_ACROBOT],
    "05_regression_tests.py": [],
}


def run_script(name: str, out: pathlib.Path, monkeypatch) -> dict:
    """Runs tutorial `name` as ``python tutorials/<name> --out OUT <short options>`` would, in
    this process; returns its globals."""
    monkeypatch.setattr(sys, "argv", [str(TUTORIALS / name), "--out", str(out), *SHORT[name]])
    return runpy.run_path(str(TUTORIALS / name), run_name="__main__")


def run_notebook(name: str, out: pathlib.Path) -> nbformat.NotebookNode:
    """Opens tutorial `name` with jupytext and executes it in a fresh kernel, its options set
    by a cell after the one tagged "parameters" (as papermill does); returns the executed
    notebook. A failing cell raises nbclient's CellExecutionError with its traceback."""
    notebook = jupytext.read(TUTORIALS / name)
    tagged = [i for i, cell in enumerate(notebook.cells) if "parameters" in cell.metadata.get("tags", [])]
    assert len(tagged) == 1, f"{name}: one cell tagged 'parameters', found {len(tagged)}"
    argv = ["--out", str(out), *SHORT[name]]
    notebook.cells.insert(tagged[0] + 1, nbformat.v4.new_code_cell(f"options = parser.parse_args({argv!r})"))
    out.mkdir(parents=True, exist_ok=True)
    client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(out)}})
    client.execute()
    return notebook


def outputs(cell) -> list:
    return cell.get("outputs", [])


@pytest.mark.parametrize("name", sorted(SHORT))
def test_each_tutorial_runs_as_a_notebook_and_ends_on_its_result_inline(name, tmp_path):
    notebook = run_notebook(name, tmp_path / "out")
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    images = [o for cell in code for o in outputs(cell) if "image/png" in o.get("data", {})]
    assert images, f"{name}: no figure shown inline"
    last = code[-1]
    assert any("image/png" in o.get("data", {}) for o in outputs(last)), f"{name}: no figure at the end"
    streams = "".join(o.get("text", "") for cell in code for o in outputs(cell) if o.get("name") == "stderr")
    assert "\x1b[" not in streams and "\r" not in streams, f"{name}: escape codes or redrawn bars"


@pytest.mark.parametrize("path", sorted(TUTORIALS.glob("0*.py")), ids=lambda p: p.name)
def test_tutorials_are_notebooks_whose_work_runs_in_top_level_cells(path):
    """Jupyter (jupytext) and VS Code open a script whose cells are marked `# %%` as a
    notebook: the imports are a cell, the options a cell tagged "parameters" read by
    `script_arguments` (never argparse on the kernel's own command line), and no work
    hides behind ``if __name__ == "__main__"`` or in a ``main()``."""
    text = path.read_text()
    lines = text.splitlines()
    cells = [i for i, line in enumerate(lines) if line.startswith("# %%")]
    assert len(cells) >= 4
    assert any(line.startswith(("import ", "from ")) for line in lines[cells[0]:cells[1]])
    assert '# %% tags=["parameters"]' in lines
    assert "options = script_arguments(parser)" in text and ".parse_args(" not in text
    assert "__main__" not in text and "def main(" not in text
    assert 'matplotlib.use(' not in text  # a notebook shows its figures inline
    assert path.name in SHORT


def test_tutorial_01_runs_and_the_feedback_rejects_the_pulse(tmp_path, monkeypatch):
    module = run_script("01_variable_stiffness_joint.py", tmp_path, monkeypatch)
    assert module["solution"].num_knots == 200
    energies = module["energies"]
    assert energies["unperturbed"] == pytest.approx(module["solution"].cost, rel=1e-3)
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


def test_tutorial_02_runs_and_ci_beats_feedforward(tmp_path, monkeypatch):
    module = run_script("02_ur10_reaching.py", tmp_path, monkeypatch)
    assert module["solution"].num_knots == 150 and module["solution"].converged
    errors = module["errors"]
    # measured: feed-forward 2.6 rad, CI 0.068 rad at T
    assert errors["CI"] < 0.15 and errors["CI"] < 0.1 * errors["feed-forward"]
    for _, _, u in module["runs"].values():
        assert np.all(np.abs(u) <= module["U_MAX"])
    assert (tmp_path / "tutorial02.png").stat().st_size > 20_000
    assert "meshcat" in (tmp_path / "tutorial02_replay.html").read_text().lower()


def test_tutorial_03_runs_ci_on_a_plant_it_does_not_know(tmp_path, monkeypatch):
    module = run_script("03_bring_your_own_plant.py", tmp_path, monkeypatch)
    assert module["solution"].converged
    assert module["saturated_fraction"] > 0.3  # the force limit shapes the plan
    errors = module["errors"]
    # measured: feed-forward 1.52, saturated LQR 0.96, CI 0.20 (|x(T) - upright|)
    assert errors["CI"] < 0.4 and errors["CI"] < 0.5 * errors["saturated LQR (28)"]
    assert errors["CI"] < 0.5 * errors["feed-forward"]
    limit = module["FORCE_LIMIT"]
    for _, _, u in module["runs"].values():
        assert np.all(np.abs(u) <= limit)
    messages = module["messages"]
    assert "continuous state" in messages["discrete state"]
    assert "input_port='force'" in messages["unknown input"] and "actuation" in messages["unknown input"]
    assert (tmp_path / "tutorial03.png").stat().st_size > 20_000


def test_tutorial_04_a_third_experiment_runs_through_the_projects_own_jobs(tmp_path, monkeypatch):
    module = run_script("04_acrobot_experiment.py", tmp_path, monkeypatch)
    experiment = module["experiment"]
    # feed-forward on the perfect model reproduces the plan's own cost through the run's summary
    unperturbed = experiment.summary(experiment.simulate("feedforward", perturbed=False))
    assert unperturbed["normalized"] == pytest.approx(1.0, abs=1e-3)
    responses = module["results"]["responses"]
    assert set(responses) == {"feedforward", "saturated_lqr", "ci"}
    # measured: perturbed feed-forward 2752x the plan's cost, CI 1.03, saturated LQR 1.03
    assert responses["feedforward"]["normalized"] > 100
    assert responses["ci"]["normalized"] < 0.01 * responses["feedforward"]["normalized"]
    assert all(entry["bound_violations"] == 0 for entry in responses.values())
    assert module["summary"]["ci"]["runs"] == 2
    for name in ("report/results.json", "report/acrobot.png", "report/replay.html",
                 "sweep/runs.jsonl", "sweep/sweep.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    again = load_scenario(module["AcrobotScenario"], tmp_path / "report" / "scenario.yaml")
    assert scenario_dict(again) == scenario_dict(experiment.scenario)  # the written scenario is the run's
    assert again.run.solver.max_iterations == 60 and list(again.run.solver.starts) == ["zero"]


def test_tutorial_05_a_golden_catches_a_gain_10_percent_off(tmp_path, monkeypatch):
    module = run_script("05_regression_tests.py", tmp_path, monkeypatch)
    assert module["again"].passed and module["invariants"] == []
    broken = module["broken"]
    assert not broken.passed
    # before the push at t = 1 s the pendulum is on its plan, where a gain changes nothing
    assert 1.0 <= broken.first.first_time < 1.2
    assert "the run leaves its golden first at t = 1" in broken.report()
    assert "(theta)" in broken.report() or "(theta_dot)" in broken.report() or "(tau)" in broken.report()
    assert module["plot"].stat().st_size > 10_000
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
