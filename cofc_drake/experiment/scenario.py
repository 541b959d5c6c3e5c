"""Scenarios: the `RunOptions` every scenario embeds, and scenarios as YAML.

A scenario is a nested dataclass: the case's own fields (plant parameters, the task)
and one field ``run: RunOptions`` (the solver, Drake's `SimulatorConfig`, the
controllers' options, the perturbations, the sweep's distribution). `load_scenario`
and `save_scenario` read and write it as YAML with Drake's ``yaml_load_typed`` /
``yaml_dump_typed``; `override_scenario` applies a YAML text on top of one (the CLI's
``--scenario-text``). Drake's YAML reader needs the field types themselves, so a
scenario's module must not use ``from __future__ import annotations``. Every job
writes the scenario it ran beside its results.
"""

import copy
import dataclasses
import pathlib

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from cofc_drake._validation import check_field_types
from cofc_drake.controllers import ControllerOptions
from cofc_drake.dynamics.discrete import simulator_config_for
from cofc_drake.files import write_text_atomically
from cofc_drake.perturbations import Pulse, PulseDistribution
from cofc_drake.solvers.solver import SolverOptions


@dataclasses.dataclass
class RunOptions:
    """What every scenario holds besides its case's own fields: how to solve, simulate,
    control, perturb and sweep. A scenario embeds it as its field ``run``.

    Attributes:
        solver: Options of the offline solve, and of CII's re-optimisation; its
            ``min_eigenvalue`` is also the Hessian floor of every controller's QP.
        simulator: Integration of the closed loop (default: error-controlled RK5 at
            accuracy 1e-9 with steps of at most 10 ms; keep ``max_step_size`` at most the
            control period).
        controllers: Options of the online controllers.
        perturbations: The pulses of a run, added where the case applies them (by
            default at the plant's input).
        sweep: The pulses a Monte Carlo sweep draws per run.
    """

    solver: SolverOptions = dataclasses.field(default_factory=SolverOptions)
    simulator: SimulatorConfig = dataclasses.field(default_factory=lambda: simulator_config_for(0.01))
    controllers: ControllerOptions = dataclasses.field(default_factory=ControllerOptions)
    perturbations: list[Pulse] = dataclasses.field(default_factory=list)
    sweep: PulseDistribution = dataclasses.field(default_factory=PulseDistribution)

    def __post_init__(self):
        check_field_types(self)


RUN_FIELDS = tuple(field.name for field in dataclasses.fields(RunOptions))
"""The fields of `RunOptions`."""


def require_run_options(schema: type) -> None:
    """TypeError unless `schema` is a scenario dataclass with a field ``run: RunOptions``."""
    if not (isinstance(schema, type) and dataclasses.is_dataclass(schema)):
        raise TypeError(f"a scenario type must be a dataclass, got {schema!r}")
    fields = {field.name: field for field in dataclasses.fields(schema)}
    if "run" not in fields or fields["run"].type not in (RunOptions, "RunOptions"):
        raise TypeError(f"{schema.__name__} must have a field 'run: RunOptions' (what every scenario "
                        "embeds: solver, simulator, controllers, perturbations, sweep)")
    try:
        default = schema()
    except TypeError as error:
        raise TypeError(f"{schema.__name__} needs a default for every field: {error}") from None
    if not isinstance(default.run, RunOptions):
        raise TypeError(f"{schema.__name__}().run must be a RunOptions, got {default.run!r}")


def with_changes(scenario, **changes):
    """`scenario` with fields replaced; a field of `RunOptions` (``perturbations=``,
    ``controllers=``, ...) goes into ``scenario.run``."""
    run = {name: changes.pop(name) for name in list(changes) if name in RUN_FIELDS}
    if run:
        changes["run"] = dataclasses.replace(changes.get("run", scenario.run), **run)
    unknown = sorted(set(changes) - {field.name for field in dataclasses.fields(scenario)})
    if unknown:
        raise ValueError(f"{type(scenario).__name__} has no field {', '.join(unknown)}")
    return dataclasses.replace(scenario, **changes)


def override_scenario(scenario, text: str, *, source: str = "--scenario-text"):
    """`scenario` with the fields that the YAML mapping `text` sets replaced, nested
    fields merged (``"{run: {solver: {max_iterations: 50}}}"`` changes one field).

    Raises:
        ValueError: naming `source`, for text that is not a mapping, unknown keys, wrong
            types or values the scenario's checks refuse.
    """
    schema = type(scenario)
    try:
        if not isinstance(yaml.safe_load(text), dict):
            raise ValueError("expected a YAML mapping such as "
                             f"'{{run: {{solver: {{max_iterations: 50}}}}}}', "
                             f"got {text!r}")
        return revalidated(yaml_load_typed(schema=schema, data=text, defaults=scenario))
    except (RuntimeError, TypeError, ValueError, KeyError, yaml.YAMLError) as error:
        reason = " ".join(str(error).split())
        raise ValueError(f"{source}: not a {schema.__name__} override: {reason}") from error


def revalidated(value):
    """`value` with every nested dataclass rebuilt through its constructor, so that the
    checks of ``__post_init__`` run on what a YAML file set field by field."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return type(value)(**{f.name: revalidated(getattr(value, f.name))
                              for f in dataclasses.fields(value) if f.init})
    if isinstance(value, list):
        return [revalidated(item) for item in value]
    return value


def load_scenario(schema: type, filename) -> object:
    """The scenario of `schema` in the YAML file `filename`; fields it leaves out keep
    the schema's defaults.

    Raises:
        ValueError: naming the file, for unknown keys, wrong types or values that the
            scenario's checks refuse.
    """
    path = pathlib.Path(filename)
    if not path.is_file():
        raise ValueError(f"scenario file {str(path)!r} does not exist")
    try:
        loaded = yaml_load_typed(schema=schema, filename=str(path), defaults=schema())
        return revalidated(loaded)
    except (RuntimeError, TypeError, ValueError, KeyError, yaml.YAMLError) as error:
        reason = " ".join(str(error).split())  # the YAML parser's messages span lines
        raise ValueError(f"{path}: not a {schema.__name__} scenario: {reason}") from error


def save_scenario(scenario, path) -> pathlib.Path:
    """Writes `scenario` as YAML (every field, so the file reproduces the run alone)."""
    return write_text_atomically(path, yaml_dump_typed(scenario))


def scenario_dict(scenario) -> dict:
    """`scenario` as plain JSON-able data (for ``results.json``)."""
    if dataclasses.is_dataclass(scenario) and not isinstance(scenario, type):
        return {f.name: scenario_dict(getattr(scenario, f.name)) for f in dataclasses.fields(scenario)}
    if isinstance(scenario, SimulatorConfig):
        return {name: getattr(scenario, name) for name in (
            "integration_scheme", "max_step_size", "accuracy", "use_error_control", "start_time",
            "target_realtime_rate", "publish_every_time_step")}
    if isinstance(scenario, (list, tuple)):
        return [scenario_dict(item) for item in scenario]
    if isinstance(scenario, np.ndarray):
        return scenario.tolist()
    return scenario


class _SimulatorConfigState(dict):
    """A `SimulatorConfig` while pickled (the pybind class does not pickle)."""


def _with_leaves(value, convert):
    """A copy of `value` (a scenario) with `convert` applied to each value that is not a
    dataclass or a list; `convert` returns its argument for the values it leaves alone."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        clone = copy.copy(value)
        for field in dataclasses.fields(value):
            setattr(clone, field.name, _with_leaves(getattr(value, field.name), convert))
        return clone
    if isinstance(value, list):
        return [_with_leaves(item, convert) for item in value]
    return convert(value)


def picklable_scenario(value):
    """`value` (a scenario) with every nested `SimulatorConfig` replaced by its fields."""
    return _with_leaves(value, lambda leaf: _SimulatorConfigState(scenario_dict(leaf))
                        if isinstance(leaf, SimulatorConfig) else leaf)


def unpickled_scenario(value):
    """The inverse of `picklable_scenario`."""
    return _with_leaves(value, lambda leaf: SimulatorConfig(**leaf)
                        if isinstance(leaf, _SimulatorConfigState) else leaf)


def with_field(scenario, path: str, value):
    """`scenario` with the field at the dotted `path` (``"run.solver.max_iterations"``) set
    to `value`, every dataclass on the way rebuilt through its constructor (so its checks run).

    Raises:
        ValueError: naming `path` when a part of it is not a field.
    """
    head, _, rest = path.partition(".")
    if not (dataclasses.is_dataclass(scenario) and head in {f.name for f in dataclasses.fields(scenario)}):
        raise ValueError(f"{type(scenario).__name__} has no field {head!r} (in {path!r})")
    inner = with_field(getattr(scenario, head), rest, value) if rest else value
    return dataclasses.replace(scenario, **{head: inner})
