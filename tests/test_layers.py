"""The package's layers, read from its own imports: a lower layer never imports a higher one.

From the bottom: the core (problem, costs, dynamics, linearisation, solvers, QP,
solution I/O, references); then controllers, plants and visualisation, each using
only the core (controllers also their own base); then the experiments (`Case`,
`Experiment`, the case registry); then the jobs written against them (report, sweep,
Table I, the Appendix); then the cases in ``diagrams/`` (installed as
``cofc_drake.diagrams``) with the CLI; and on top the package's flat API,
``cofc_drake/__init__.py``, which no module of the package imports. Imports inside
functions count too; the project imports nothing of its own inside a function; the
controllers and the experiment package have no import cycle among themselves; no
module imports a case: the CLI and the jobs reach cases through the registry only.
"""

import ast
import importlib.metadata
import pathlib

import pytest

from cofc_drake.experiment import ENTRY_POINT_GROUP, cases

ROOT = pathlib.Path(__file__).resolve().parents[1]
RANK = {"core": 0, "controllers": 1, "plants": 1, "visualization": 1, "experiment": 2, "jobs": 3,
        "testing": 3, "pytest_plugin": 4, "diagrams": 4, "api": 5}


def layer(module: str) -> str:
    """The layer of a module name under cofc_drake (cofc_drake.diagrams is the top-level folder;
    the package itself is the flat API)."""
    parts = module.split(".")[1:]
    if not parts:
        return "api"
    if parts[0] in RANK:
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
    """The cofc_drake modules a file imports, at any depth of the file (``from cofc_drake
    import testing`` imports the submodule, not the package's flat API). Imports under
    ``if TYPE_CHECKING:`` are for annotations only and never run: they do not count."""
    tree = ast.parse(path.read_text())
    typing_only = {id(inner) for node in ast.walk(tree)
                   if isinstance(node, ast.If) and isinstance(node.test, ast.Name)
                   and node.test.id == "TYPE_CHECKING"
                   for inner in ast.walk(node)}
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.module == "cofc_drake":
            for alias in node.names:
                submodule = ROOT / "cofc_drake" / alias.name
                is_module = submodule.with_suffix(".py").exists() or (submodule / "__init__.py").exists()
                found.add(f"cofc_drake.{alias.name}" if is_module else "cofc_drake")
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cofc_drake"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cofc_drake"))
    return found


def test_the_layer_map_knows_every_module():
    names = {name for name, _ in modules()}
    assert {"cofc_drake", "cofc_drake.solvers.solver", "cofc_drake.controllers.offline",
            "cofc_drake.plants.ur10", "cofc_drake.experiment.case", "cofc_drake.jobs.report",
            "cofc_drake.diagrams.cli"} <= names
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
    assert RANK[layer(next(iter(imports(source))))] > RANK[layer("cofc_drake.solvers.solver")]


@pytest.mark.parametrize("package", ["cofc_drake.controllers", "cofc_drake.experiment", "cofc_drake.kernels"])
def test_a_package_has_no_import_cycle(package):
    graph = {name: {m for m in imports(path) if m.startswith(package + ".")}
             for name, path in modules() if name.startswith(package + ".")}

    def reaches(start, target, seen=()):
        return any(m == target or (m not in seen and reaches(m, target, (*seen, m)))
                   for m in graph.get(start, ()))

    cycles = sorted(name for name in graph if reaches(name, name))
    assert not cycles, f"import cycle through {cycles}"


def case_modules() -> set[str]:
    """The modules that define a `Case` subclass (read from their classes, not listed here)."""
    found = set()
    for name, path in modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    (isinstance(b, ast.Name) and b.id == "Case")
                    or (isinstance(b, ast.Attribute) and b.attr == "Case")
                    for b in node.bases):
                found.add(name)
    return found


def test_no_module_imports_a_case_the_registry_finds_them():
    cases = case_modules()
    assert {"cofc_drake.diagrams.vsa_case_study", "cofc_drake.diagrams.ur10_experiment",
            "cofc_drake.diagrams.cartpole"} <= cases
    for name, path in modules():
        assert not imports(path) & cases, f"{name} imports the cases {sorted(imports(path) & cases)}"


def test_every_case_is_registered_by_an_entry_point():
    entries = {entry.name: entry.value for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}
    registered_modules = {value.split(":")[0] for value in entries.values()}
    assert registered_modules == case_modules()
    for name, case in cases().items():
        assert case.__module__ in registered_modules and name in entries


def test_no_module_of_the_package_imports_its_flat_api():
    for name, path in modules():
        if name != "cofc_drake":
            assert "cofc_drake" not in imports(path), f"{name} imports the package root"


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


def test_the_case_test_catches_a_module_importing_a_case(tmp_path):
    source = tmp_path / "jobs_report.py"
    source.write_text("from cofc_drake.diagrams.cartpole import CartPoleCase\n")
    assert imports(source) & case_modules() == {"cofc_drake.diagrams.cartpole"}
