"""The flat public API: every public name from ``cofc_drake`` itself, as the README and the
tutorials use it."""

import ast
import importlib
import pathlib
import re

import numpy as np

import cofc_drake
from cofc_drake.controllers import riccati_coefficients
from cofc_drake.dynamics.linearization import CQPCoefficients, Trajectory
from cofc_drake.jobs.appendix import lq_case

REPO = pathlib.Path(__file__).resolve().parents[1]


def code_blocks(markdown: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown, re.S)


def imported_names(source: str) -> list[tuple[str, str]]:
    """(module, name) of every ``from cofc_drake... import name`` in `source`."""
    return [(node.module, alias.name) for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cofc_drake")
            for alias in node.names]


def test_every_name_of_all_is_there_and_all_is_sorted_and_unique():
    assert cofc_drake.__all__ == sorted(set(cofc_drake.__all__))
    missing = [name for name in cofc_drake.__all__ if not hasattr(cofc_drake, name)]
    assert not missing
    assert {"SuccessiveApproximationSolver", "ConstrainedFeedbackController", "Case", "Experiment",
            "RunOptions", "register_case", "__version__"} <= set(cofc_drake.__all__)


def test_the_readme_imports_from_the_package_itself():
    blocks = code_blocks((REPO / "README.md").read_text())
    assert blocks
    for module, name in (pair for block in blocks for pair in imported_names(block)):
        submodule = module != "cofc_drake"
        assert not submodule, f"the README imports {name} from {module}; from cofc_drake it is"
        assert name in cofc_drake.__all__ or importlib.util.find_spec(f"cofc_drake.{name}"), name


def test_the_tutorials_import_from_the_package_itself_and_its_jobs():
    for path in sorted((REPO / "tutorials").glob("*.py")):
        for module, name in imported_names(path.read_text()):
            assert module in ("cofc_drake", "cofc_drake.jobs"), f"{path.name} imports {name} from {module}"
            assert (hasattr(importlib.import_module(module), name)
                    or importlib.util.find_spec(f"{module}.{name}")), f"{path.name}: {module}.{name}"


def test_every_record_with_a_cqp_is_one_cqp_type():
    """The offline plan, the solver's iterate and the Riccati coefficients are each a
    `CQPCoefficients`: one type for the per-knot cQP. At the optimum the plan's and the
    iterate's cQP at dx = 0 keep the plan (du = 0, the KKT conditions of the discrete
    problem); the Riccati cQP (37) need not where a bound is active (the Appendix)."""
    problem, solution, options = lq_case()
    iterate = cofc_drake.SuccessiveApproximationSolver(problem, options=options).linearize(
        0, solution.x, solution.u)
    riccati = riccati_coefficients(problem, solution)
    qp = cofc_drake.BoxQP(problem.num_inputs)
    for record in (solution, iterate, riccati):
        assert isinstance(record, CQPCoefficients) and record.num_knots == problem.num_knots
    for record in (solution, iterate):  # both trajectories, one type: u, x, R, r, cost
        assert isinstance(record, Trajectory)
        assert record.cost == problem.trajectory_cost(record.x, record.u)
        for k in range(record.num_knots):
            du = qp.solve(record.hessian[k], record.linear_term(k, np.zeros(problem.num_states)),
                          problem.u_min - solution.u[k], problem.u_max - solution.u[k]).x
            np.testing.assert_allclose(du, 0.0, atol=1e-6)
