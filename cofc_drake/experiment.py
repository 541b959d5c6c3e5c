"""What every experiment provides to the jobs: the `Experiment` interface, its `RunLog`, typed scenarios.

An experiment is a plant with its optimal-control problem(s), a registry of
controllers and one closed-loop diagram. The jobs (`cofc_drake.jobs`: the report,
the Monte Carlo sweep, Table I, the Appendix) are written once against this
interface; the case studies of the paper (``diagrams/``) and a user's own plant
(``tutorials/04_acrobot_experiment.py``) implement it.

A scenario is a nested dataclass (plant parameters, `SolverOptions`, Drake's
`SimulatorConfig`, `cofc_drake.controllers.ControllerOptions`, perturbations) that `load_scenario` and
`save_scenario` read and write as YAML with Drake's ``yaml_load_typed`` /
``yaml_dump_typed``. Every job writes the scenario it ran beside its results.
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import pathlib
import time
from collections.abc import Callable, Sequence
from typing import ClassVar

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort, System
from pydrake.systems.primitives import Adder, LogVectorOutput
from tqdm.auto import tqdm

from cofc_drake._validation import as_vector
from cofc_drake.controllers import PolicyController, Status, status_columns
from cofc_drake.dynamics import control_input_port, simulator_config_for
from cofc_drake.files import write_text_atomically
from cofc_drake.perturbations import PulseDistribution, make_pulse_source
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solver import SolverOptions

# --- scenarios as YAML --------------------------------------------------------------------------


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


def _picklable(value):
    """`value` (a scenario) with every nested `SimulatorConfig` replaced by its fields."""
    return _with_leaves(value, lambda leaf: _SimulatorConfigState(scenario_dict(leaf))
                        if isinstance(leaf, SimulatorConfig) else leaf)


def _unpickled(value):
    """The inverse of `_picklable`."""
    return _with_leaves(value, lambda leaf: SimulatorConfig(**leaf)
                        if isinstance(leaf, _SimulatorConfigState) else leaf)


# --- one closed-loop run ------------------------------------------------------------------------


@dataclasses.dataclass
class RunLog:
    """One closed-loop run, sampled at the control period on the knots t_0 .. t_end.

    The loggers sample just before the update at t_k, so ``u[k]`` is the input held
    over [t_{k-1}, t_k) (u[0] is the controller's initial output).

    Attributes:
        controller: The registry name of the controller that ran.
        t: Sample times (K,) [s].
        x: The plant's state (K, n).
        u: The controller's ``actuation`` output (K, m).
        status: The controller's ``status`` output (K, 5); `fields` names its columns.
        wall_seconds: Wall-clock time of the simulation [s].
        signals: Further logged signals by name, each (K, ...).
        final_state: The plant's state at the end of the run (n,).
        names: Element names of ``x`` and ``u`` where the plant has them (e.g. a
            `MultibodyPlant`'s state and actuator names), for reports; {} when unknown.
    """

    controller: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: np.ndarray
    wall_seconds: float
    signals: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    final_state: np.ndarray | None = None
    names: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)

    @property
    def fields(self) -> Status:
        """The status columns by name (``log.fields.solve_time``)."""
        return status_columns(self.status)

    @property
    def fallbacks(self) -> int:
        """Updates whose output was the clamped feed-forward."""
        return int(np.sum(self.fields.fallback > 0))

    @property
    def qp_failures(self) -> int:
        """Updates whose QP did not report SOLVED (the initial sample excluded)."""
        return int(np.sum(self.fields.qp_status[1:] != 0))

    @property
    def update_seconds(self) -> np.ndarray:
        """Wall time of every feedback [s] (the initial sample excluded)."""
        return self.fields.solve_time[1:]

    @property
    def step_seconds(self) -> np.ndarray:
        """Wall time of every step's work in this thread [s]: the feedback and, in
        deterministic mode, the preparation (the initial sample excluded)."""
        return self.fields.solve_time[1:] + self.fields.preparation_time[1:]

    @property
    def preparation_seconds(self) -> np.ndarray:
        """The wall time of every preparation that finished [s] (CII, RTI-MPC)."""
        times = self.fields.preparation_time
        return times[times > 0]

    @property
    def applied_inputs(self) -> np.ndarray:
        """The input held over [t_k, t_{k+1}) for every knot but the last (K - 1, m): the
        logged ``u`` shifted by one sample (the loggers sample before the update)."""
        return self.u[1:]

    def knot_trajectory(self, num_knots: int) -> tuple[np.ndarray, np.ndarray]:
        """(x (N + 1, n), u (N, m)) of the run on the knots t_0 .. t_N, u_k the input held
        over [t_k, t_{k+1}), aligned as a plan's; N = `num_knots`.

        Raises:
            ValueError: if the run is shorter than N steps.
        """
        if len(self.x) < num_knots + 1:
            raise ValueError(f"the run has {len(self.x)} samples; {num_knots} knots need {num_knots + 1}")
        x = self.x[:num_knots + 1].copy()
        if len(self.x) == num_knots + 1 and self.final_state is not None:
            x[-1] = self.final_state  # the state at t_N itself, not a sample just before
        return x, self.applied_inputs[:num_knots]

    def cost(self, problem, *, start_knot: int = 0) -> float:
        """The discrete cost of `problem` along the run, from its knot `start_knot`
        (`OptimalControlProblem.trajectory_cost` of `knot_trajectory`)."""
        x, u = self.knot_trajectory(problem.num_knots - start_knot)
        return float(problem.trajectory_cost(x, u, start_knot))

    def bound_violations(self, u_min, u_max, *, tolerance: float = 1e-12) -> int:
        """Samples with an input outside [u_min - tol, u_max + tol]."""
        return int(np.sum(np.any((self.u < np.asarray(u_min) - tolerance)
                                 | (self.u > np.asarray(u_max) + tolerance), axis=1)))


def add_loggers(builder: DiagramBuilder, *, period: float, **ports: OutputPort) -> None:
    """One `VectorLogSink` named ``<name>_logger`` per port, sampling every `period` [s],
    and each port exported under its name."""
    for name, port in ports.items():
        logger = LogVectorOutput(port, builder, publish_period=period)
        logger.set_name(f"{name}_logger")
        builder.ExportOutput(port, name)


def run_diagram(diagram: Diagram, *, controller: str, duration: float, simulator_config: SimulatorConfig,
                set_initial_state: Callable, realtime: bool = False, progress: bool = False,
                signals: Sequence[str] = ()) -> RunLog:
    """Simulates a diagram of `add_loggers` over [0, duration] and returns its `RunLog`.

    Args:
        diagram: Has loggers ``state_logger``, ``actuation_logger``, ``status_logger``
            (and ``<name>_logger`` for each of `signals`) and a subsystem ``controller``.
        controller: The registry name recorded in the log.
        duration: Simulated time [s].
        simulator_config: Drake's integrator settings (applied as given).
        set_initial_state: Called with the root context before the simulator starts.
        realtime: Pace the simulation to wall-clock time (target real-time rate 1).
        progress: Show a progress bar in 0.1 s steps of simulated time.
    """
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config, simulator)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    set_initial_state(context)
    simulator.Initialize()
    chunks = max(1, int(round(duration / 0.1)))
    bar = tqdm(total=chunks, desc=f"simulate {controller}", disable=not progress, leave=False)
    start = time.perf_counter()
    try:
        for i in range(1, chunks + 1):
            simulator.AdvanceTo(duration * i / chunks)
            bar.update(1)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    logs = {name: diagram.GetSubsystemByName(f"{name}_logger").FindLog(context)
            for name in ("state", "actuation", "status", *signals)}
    return RunLog(controller=controller, t=logs["state"].sample_times(), x=logs["state"].data().T,
                  u=logs["actuation"].data().T, status=logs["status"].data().T, wall_seconds=wall,
                  signals={name: logs[name].data().T for name in signals},
                  final_state=np.array(diagram.GetOutputPort("state").Eval(context)))


def _state_output_port(plant: System, state_port: str | None) -> OutputPort:
    names = [plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())]
    if state_port is None:
        if plant.HasOutputPort("state"):
            return plant.GetOutputPort("state")
        if len(names) == 1:
            return plant.get_output_port(0)
        raise ValueError(f"the plant has the output ports {names}; name its state with state_port=")
    if not plant.HasOutputPort(state_port):
        raise ValueError(f"state_port={state_port!r} is not an output of the plant; it has {names}")
    return plant.GetOutputPort(state_port)


def _initial_state_setter(plant: System, x0: np.ndarray) -> Callable:
    """Sets `plant`'s state to x0 in a root context: a MultibodyPlant's positions and
    velocities, or the plant's continuous state, or its only discrete state group."""
    if isinstance(plant, MultibodyPlant):
        return lambda root: plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(root), x0)
    context = plant.CreateDefaultContext()
    if context.num_continuous_states() == len(x0) and context.num_discrete_state_groups() == 0:
        return lambda root: plant.GetMyMutableContextFromRoot(root).SetContinuousState(x0)
    if context.num_continuous_states() == 0 and context.num_discrete_state_groups() == 1 \
            and context.get_discrete_state(0).size() == len(x0):
        return lambda root: plant.GetMyMutableContextFromRoot(root).SetDiscreteState(x0)
    raise ValueError(f"x0 has {len(x0)} entries; the plant has {context.num_continuous_states()} continuous "
                     f"states and {context.num_discrete_state_groups()} discrete state groups, which "
                     "simulate_closed_loop cannot set from it")


def simulate_closed_loop(plant: System, controller, *, x0, duration: float, perturbation=None,
                         simulator_config: SimulatorConfig | None = None, name: str = "controller",
                         input_port: str | None = None, state_port: str | None = None,
                         state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                         progress: bool = False) -> RunLog:
    """One call for a closed loop: `controller` drives `plant` from `x0` over [0, duration].

    The diagram: the plant's state output feeds the controller's ``estimated_state``; the
    controller's ``actuation``, plus the perturbation when there is one, is the plant's
    input. The state, the controller's ``actuation`` and its ``status`` are logged at the
    control period (`add_loggers`) and returned as a `RunLog` (`run_diagram`), ready for
    `cofc_drake.testing.compare_with_golden` and `check_invariants`. A Drake system
    belongs to one diagram: pass a fresh plant and controller to every call.

    Args:
        plant: A Drake system with a vector input of the controller's size (its port named
            `input_port`; default: a port named "actuation", else its only vector input)
            and a state output (`state_port`; default: a port named "state", else its only
            output). A `MultibodyPlant` works as it is.
        controller: A cofc-drake controller (any `PolicyController`).
        x0: The plant's initial state (n,), set as a MultibodyPlant's positions and
            velocities, or as the continuous (or only discrete) state.
        duration: Simulated time [s].
        perturbation: Added to the controller's output at the plant's input: a list of
            `cofc_drake.perturbations.Pulse`, or a Drake system whose one output has the
            input's size.
        simulator_config: Drake's integrator settings (default `simulator_config_for` the
            control period: error-controlled RK5 at accuracy 1e-9).
        name: The controller's name in the log (and in a golden).
        state_names, input_names: Element names of x and u for reports (default: a
            MultibodyPlant's state and actuator names, else none).
        progress: Show a progress bar.

    Raises:
        ValueError: naming the port, the size or the value that does not fit.
    """
    if not isinstance(controller, PolicyController):
        raise ValueError(f"controller must be a cofc-drake controller (a PolicyController), got "
                         f"{type(controller).__name__}")
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got duration={duration!r}")
    if input_port is None and plant.HasInputPort("actuation"):
        input_port = "actuation"
    actuation_port = control_input_port(plant, input_port)
    state_output = _state_output_port(plant, state_port)
    n, m = state_output.size(), actuation_port.size()
    x0 = as_vector("x0", x0, n)
    if controller.get_estimated_state_input_port().size() != n:
        raise ValueError(f"the controller reads {controller.get_estimated_state_input_port().size()} states, "
                         f"the plant's {state_output.get_name()!r} has {n}")
    if controller.get_actuation_output_port().size() != m:
        raise ValueError(f"the controller outputs {controller.get_actuation_output_port().size()} inputs, "
                         f"the plant's {actuation_port.get_name()!r} takes {m}")
    set_initial_state = _initial_state_setter(plant, x0)
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    builder.AddNamedSystem("controller", controller)
    builder.Connect(state_output, controller.get_estimated_state_input_port())
    actuation = controller.get_actuation_output_port()
    if perturbation is not None:
        source = (perturbation if isinstance(perturbation, System)
                  else make_pulse_source(list(perturbation), m))
        if source.num_output_ports() != 1 or source.get_output_port(0).size() != m:
            raise ValueError(f"the perturbation must have one output of size {m}, the plant's input")
        builder.AddNamedSystem("perturbation", source)
        total = builder.AddNamedSystem("perturbed_actuation", Adder(2, m))
        builder.Connect(actuation, total.get_input_port(0))
        builder.Connect(source.get_output_port(0), total.get_input_port(1))
        actuation = total.get_output_port()
    builder.Connect(actuation, actuation_port)
    add_loggers(builder, period=controller.time_step, state=state_output,
                actuation=controller.get_actuation_output_port(), status=controller.get_status_output_port())
    diagram = builder.Build()
    if state_names is None and isinstance(plant, MultibodyPlant):
        state_names = plant.GetStateNames(add_model_instance_prefix=False)
    if input_names is None and isinstance(plant, MultibodyPlant):
        input_names = plant.GetActuatorNames(add_model_instance_prefix=False)
    names = {}
    for key, given, size in (("x", state_names, n), ("u", input_names, m)):
        if given is not None:
            given = tuple(str(item) for item in given)
            if len(given) != size:
                raise ValueError(f"{len(given)} names for {key}, which has {size} entries")
            names[key] = given
    log = run_diagram(diagram, controller=name, duration=float(duration),
                      simulator_config=simulator_config or simulator_config_for(controller.time_step),
                      set_initial_state=set_initial_state, progress=progress)
    log.names = names
    return log


# --- the interface ------------------------------------------------------------------------------


class Experiment(abc.ABC):
    """A plant, its optimal-control problem(s), a controller registry and one closed loop.

    Subclasses set the class attributes and implement the abstract methods; the jobs
    use nothing else. An experiment holds its scenario and, once `solve` has run, its
    offline solutions; it pickles as those two (Drake systems are rebuilt lazily), so
    a sweep ships it to worker processes.

    Class attributes:
        name: The experiment's command name (``cofc-drake <name>``).
        scenario_type: The scenario dataclass.
        controllers: Every controller name `make_controller` knows, in display order.
        default_controllers: The responses a report runs by default.
        slow_controllers: Those that run far slower than real time (asked for by name).
        sweep_controllers: A sweep's default controllers (empty: `default_controllers`).
        labels: Display names of the responses.
        figure_name: The report's figure file.
        cost_name: What ``cost`` in a summary measures (axis labels, tables).
        success_threshold: A sweep run succeeds when its ``task_error`` is at most this.
        table1_horizons: Windows nT [knots] at which Table I times the controllers.
        closed_loop_controllers: Those Table I runs in the perturbed closed loop.
        replay_controllers: The runs a replay shows side by side (those the report ran).
        problem_fields: Scenario fields that define the problem(s).
        closed_loop_fields: Scenario fields that change only the closed loop (the problems,
            the plan and the baseline stay).
    """

    name: ClassVar[str]
    scenario_type: ClassVar[type]
    controllers: ClassVar[tuple[str, ...]]
    default_controllers: ClassVar[tuple[str, ...]]
    slow_controllers: ClassVar[tuple[str, ...]] = ()
    sweep_controllers: ClassVar[tuple[str, ...]] = ()
    labels: ClassVar[dict[str, str]] = {}
    figure_name: ClassVar[str] = "responses.png"
    cost_name: ClassVar[str] = "cost"
    success_threshold: ClassVar[float] = 5.0
    table1_horizons: ClassVar[tuple[int, ...]] = (5, 10, 20, 50, 100, 200)
    replay_controllers: ClassVar[tuple[str, ...]] = ("ci", "saturated_lqr", "feedforward")
    closed_loop_controllers: ClassVar[tuple[str, ...]] = ("feedforward", "ci", "cii", "rti",
                                                          "riccati_cqp", "saturated_lqr")
    problem_fields: ClassVar[tuple[str, ...]] = ()
    closed_loop_fields: ClassVar[tuple[str, ...]] = ("perturbations", "controllers", "sweep")

    def __init__(self, scenario=None, *, solutions: dict[str, Solution] | None = None):
        """
        Args:
            scenario: An instance of `scenario_type` (default: its defaults). Never mutated.
            solutions: Offline solutions by problem name, as `solutions` returns them
                (skips `solve`).
        """
        scenario = self.scenario_type() if scenario is None else scenario
        if not isinstance(scenario, self.scenario_type):
            raise TypeError(f"{type(self).__name__} needs a {self.scenario_type.__name__}, "
                            f"got scenario={scenario!r}")
        self.scenario = scenario
        self._solutions = None if solutions is None else dict(solutions)
        self._baseline = None
        self._built: dict[str, object] = {}

    def __getstate__(self):
        return {"scenario": _picklable(self.scenario), "_solutions": self._solutions,
                "_baseline": self._baseline}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.scenario = _unpickled(self.scenario)
        self._built = {}

    def _memo(self, key: str, make: Callable):
        """What `make()` returns, built once per experiment object (not pickled)."""
        if key not in self._built:
            self._built[key] = make()
        return self._built[key]

    def replace(self, **changes) -> Experiment:
        """The same experiment with scenario fields replaced, its offline solutions kept.

        ``replace(controllers=...)`` swaps controller options, ``replace(perturbations=...)``
        the pulses. Raises ValueError for a change of a field in `problem_fields` once
        solved (the solutions would belong to another problem)."""
        moved = [name for name in changes if name in self.problem_fields
                 and changes[name] != getattr(self.scenario, name)]
        if moved and self._solutions is not None:
            raise ValueError(f"{', '.join(moved)} define the problem; make a new {type(self).__name__} "
                             "for other values")
        other = type(self)(dataclasses.replace(self.scenario, **changes), solutions=self._solutions)
        if set(changes) <= set(self.closed_loop_fields):  # problems, plan and baseline still hold
            other._built = dict(self._built)
            other._baseline = self._baseline
        return other

    def key(self) -> str:
        """Identifies the scenario and the solutions (a worker's cache key)."""
        prints = "" if self._solutions is None else ",".join(
            f"{k}:{s.problem_fingerprint}:{s.cost!r}" for k, s in sorted(self._solutions.items()))
        return f"{type(self).__name__}({self.scenario!r})[{prints}]"

    # offline
    @abc.abstractmethod
    def problems(self) -> dict[str, OptimalControlProblem]:
        """The optimal-control problems by name (the first is the main one)."""

    @abc.abstractmethod
    def solve(self, *, progress: bool = False, check: bool = True, cache=None) -> dict:
        """Computes (or loads) the offline solutions and returns their figures for the
        report's ``solver`` entry. `check` asks for an independent check where the
        experiment has one; `cache` is a `PlanCache` where the experiment uses one."""

    def use_solutions(self, solutions: dict[str, Solution]) -> None:
        """Makes `solutions` the offline solutions (what a `solve` ends with): everything built
        from earlier ones (the plan, the baseline run and cost) is dropped, the problems kept."""
        self._solutions = dict(solutions)
        self._baseline = None
        self._built = {key: value for key, value in self._built.items() if key == "problems"}

    @property
    def solved(self) -> bool:
        """Whether the offline solutions are there (from `solve` or the constructor)."""
        return self._solutions is not None

    @property
    def solutions(self) -> dict[str, Solution]:
        if self._solutions is None:
            raise RuntimeError(f"{type(self).__name__}: call solve() (or pass solutions=) first")
        return self._solutions

    @property
    def problem(self) -> OptimalControlProblem:
        """The main problem (Table I, the Appendix)."""
        return next(iter(self.problems().values()))

    @property
    def solution(self) -> Solution:
        """The main problem's solution."""
        return self.solutions[next(iter(self.problems()))]

    @property
    def solver_options(self) -> SolverOptions:
        return self.scenario.solver

    # closed loop
    @abc.abstractmethod
    def make_controller(self, name: str):
        """The controller system `name` of `controllers` (ports ``estimated_state`` ->
        ``actuation``, ``status``)."""

    @abc.abstractmethod
    def make_diagram(self, *, controller: str, meshcat=None, perturbed: bool = True) -> Diagram:
        """The closed loop with `controller`, loggers and (with a Meshcat) a visualiser."""

    @abc.abstractmethod
    def simulate(self, controller: str, *, meshcat=None, perturbed: bool = True, realtime: bool = False,
                 progress: bool = False) -> RunLog:
        """Runs `make_diagram(controller=...)` over the scenario's duration."""

    @abc.abstractmethod
    def summary(self, log: RunLog) -> dict:
        """The figures of one run; always ``cost``, ``normalized`` (cost over
        `baseline_cost`), ``task_error``, ``bound_violations`` and ``fallbacks``."""

    @abc.abstractmethod
    def baseline_cost(self) -> float:
        """What ``normalized`` divides by."""

    @abc.abstractmethod
    def drawn(self, rng: np.random.Generator) -> tuple[Experiment, dict]:
        """The experiment under one random draw of the scenario's ``sweep`` distribution
        (perturbations and, where the experiment has one, a model error), with the
        draws as JSON-able data."""

    @property
    def sweep_distribution(self) -> PulseDistribution:
        return self.scenario.sweep

    # report
    def extra_responses(self, *, progress: bool = False) -> dict[str, RunLog]:
        """Runs the report adds to the controllers' (e.g. an unperturbed baseline)."""
        return {}

    def describe_solve(self, solver: dict) -> str:
        """A line or two on the offline solve for the report's printout."""
        return ""

    def plan_summary(self) -> dict:
        """The report's ``plan`` entry: figures of the offline plan."""
        return {}

    offline_files: ClassVar[tuple[str, ...]] = ()
    """The files `save_offline` writes."""

    def save_offline(self, out_dir: pathlib.Path) -> list[str]:
        """Writes the offline solutions the report keeps (`offline_files`); returns their names."""
        return []

    @abc.abstractmethod
    def format_table(self, results: dict) -> str:
        """The report's printed table of its ``responses``."""

    @abc.abstractmethod
    def plot(self, logs: dict[str, RunLog], path: pathlib.Path) -> pathlib.Path:
        """The report's figure of the runs."""

    def replay_camera(self) -> tuple | None:
        """(camera position, target) of a replay without `make_playback`, or None for
        Meshcat's default."""
        return None

    def make_playback(self, meshcat, logs: dict[str, RunLog]):
        """The `cofc_drake.visualization.playback.Playback` of `logs` (by controller name)
        in `meshcat`: the runs side by side, the plan as a ghost on each, the perturbation
        windows marked. None (the default) makes a replay re-run `replay_controllers[0]`
        with the diagram's own Meshcat drawing instead."""
        return None

    @property
    def duration(self) -> float:
        """Simulated time of a closed-loop run [s]."""
        return float(self.problem.horizon)
