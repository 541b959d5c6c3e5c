"""The package's layers, read from its own imports: a lower layer never imports a higher one.

From the bottom: the core (problem, costs, dynamics, linearisation, solvers, QP,
solution I/O, references); then controllers, plants and visualisation, each using
only the core (controllers also their own base); then the `Experiment` interface;
then the jobs written against it (report, sweep, Table I, the Appendix); then the
case studies in ``diagrams/`` (installed as ``cofc_drake.diagrams``) with the CLI, the
one module that knows every experiment. Imports inside functions count too; the
project imports nothing of its own inside a function; the controllers have no import
cycle among themselves.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RANK = {"core": 0, "controllers": 1, "plants": 1, "visualization": 1, "experiment": 2, "jobs": 3,
        "testing": 3, "pytest_plugin": 3, "diagrams": 4}


def layer(module: str) -> str:
    """The layer of a module name under cofc_drake (cofc_drake.diagrams is the top-level folder)."""
    parts = module.split(".")[1:]
    if parts and parts[0] in RANK:
        return parts[0]
    return "core"


def modules():
    """(module name, path) of every source file, with diagrams/ as installed."""
    for base, package in ((ROOT / "cofc_drake", "cofc_drake"), (ROOT / "diagrams", "cofc_drake.diagrams")):
        for path in sorted(base.rglob("*.py")):
            parts = path.relative_to(base).with_suffix("").parts
            name = ".".join([package, *parts])
            yield name.removesuffix(".__init__"), path


def imports(path: pathlib.Path) -> set[str]:
    """The cofc_drake modules a file imports, at any depth of the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cofc_drake"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cofc_drake"))
    return found


def test_the_layer_map_knows_every_module():
    names = {name for name, _ in modules()}
    assert {"cofc_drake.solver", "cofc_drake.controllers.offline", "cofc_drake.plants.ur10",
            "cofc_drake.experiment", "cofc_drake.jobs.report", "cofc_drake.jobs.sweep",
            "cofc_drake.jobs.table1", "cofc_drake.jobs.appendix",
            "cofc_drake.diagrams.vsa_case_study", "cofc_drake.diagrams.cli"} <= names
    assert {layer(n) for n in names} == set(RANK)


@pytest.mark.parametrize("name, path", list(modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_no_module_imports_a_higher_layer(name, path):
    here = layer(name)
    upward = sorted(m for m in imports(path) if RANK[layer(m)] > RANK[here]
                    or (RANK[layer(m)] == RANK[here] and layer(m) != here))
    assert not upward, f"{name} ({here}) imports {upward}"


def test_the_layer_test_catches_an_upward_import(tmp_path):
    source = tmp_path / "solver.py"
    source.write_text("def f():\n    from cofc_drake.controllers import lqr_gains\n")
    assert RANK[layer(next(iter(imports(source))))] > RANK[layer("cofc_drake.solver")]


def test_controllers_have_no_import_cycle():
    graph = {name: {m for m in imports(path) if m.startswith("cofc_drake.controllers.")}
             for name, path in modules() if name.startswith("cofc_drake.controllers.")}

    def reaches(start, target, seen=()):
        return any(m == target or (m not in seen and reaches(m, target, (*seen, m)))
                   for m in graph.get(start, ()))

    cycles = sorted(name for name in graph if reaches(name, name))
    assert not cycles, f"import cycle through {cycles}"


def test_only_the_cli_knows_more_than_one_experiment():
    experiments = {"cofc_drake.diagrams.vsa_case_study", "cofc_drake.diagrams.ur10_experiment"}
    for name, path in modules():
        known = {m for m in imports(path) if m in experiments} | ({name} & experiments)
        if name != "cofc_drake.diagrams.cli":
            assert len(known) <= 1, f"{name} knows {sorted(known)}"


OPTIONAL = {"matplotlib", "matplotlib.pyplot", "distributed", "crocoddyl", "pinocchio"}


@pytest.mark.parametrize("name, path", list(modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_imports_sit_at_the_top_except_optional_heavy_ones(name, path):
    tree = ast.parse(path.read_text())
    nested = []
    for function in ast.walk(tree):
        if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(function):
                if isinstance(node, ast.Import):
                    nested += [a.name for a in node.names if a.name not in OPTIONAL]
                elif isinstance(node, ast.ImportFrom) and node.module not in OPTIONAL:
                    nested.append(node.module)
    assert not nested, f"{name} imports {nested} inside a function"
