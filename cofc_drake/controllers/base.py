"""What every controller of cofc-drake shares: a policy (the law's math) in one LeafSystem.

A `Policy` is a plain object with the math of one law: its feedback at knot k,
its fallback input and, for CII and RTI-MPC, the preparation of the next step.
Whatever changes during a run (warm starts, the plan being followed, a prepared
window) is the policy's *memory*, which the policy returns and never keeps: the
`PolicyController` that wraps it stores the memory in its Context, so one
controller serves any number of contexts and simulators.

`PolicyController` declares two periodic events at the control period:
``feedback`` (reads ``estimated_state``, applies the policy's law, stores u_k on
``actuation``) and, for a policy that prepares, ``preparation`` (from the state
and the input of t_k, prepares what the feedback at t_{k+1} uses). In
deterministic mode the preparation runs inline; in real-time mode it is handed to the
controller's worker (threads of this process, or a forked process) and the feedback at
t_{k+1} collects it, waiting at most until its deadline. `SchedulePolicy` plays the
policies of several sub-problems one after another (a composite task).
"""

from __future__ import annotations

import abc
import concurrent.futures
import math
import multiprocessing
import time
import typing
import warnings
import weakref

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from cofc_drake._validation import as_vector, require_positive
from cofc_drake.controllers.process_worker import ProcessPreparer, array_bytes, process_has_ended
from cofc_drake.controllers.thread_worker import (
    CompiledPreparer,
    DeclinedJobError,
    ThreadPreparer,
    above_caller,
)
from cofc_drake.kernels.signals import FUTEX_AVAILABLE
from cofc_drake.qp.box_qp import QPStatus
from cofc_drake.qp.state_bounded import StateBoundStatus

STATUS_FIELDS = ("qp_status", "fallback", "solve_time", "deadline_misses", "preparation_time",
                 "budget_overruns", "state_bounds")
"""Entries of every controller's ``status`` output, in order.

qp_status is a `QPStatus` code of the last feedback (SOLVED when no QP was needed),
fallback is 1 when the last output is the clamped feed-forward because the input or
the QP was unusable or (real-time mode) the feedback overran its budget, solve_time
[s] is the wall time of the last feedback event, deadline_misses counts missed
preparations (real-time mode), preparation_time [s] is the wall time of the
preparation finished in the last step (0 when none did), and budget_overruns counts
feedback and preparation events that took longer than the controller's wall-clock
budget (real-time mode; always 0 in deterministic mode), and state_bounds is a
`StateBoundStatus` code of the last feedback: what the one-step-ahead state bounds of
CI and CII did (OFF for a law without them). The two wall times are reported in both
modes; in deterministic mode nothing else depends on them.
"""

MODES = ("deterministic", "realtime")
"""A controller's modes. Deterministic: no wall clock reaches the output or the state, so a
run is the same on any machine and under any load; an update's work is bounded by its
QP's iteration cap and, for a preparation, its fixed number of solver passes. Real time:
wall-clock budgets and deadlines (`PolicyController`), for a Simulator paced at real time."""

TRUST_FACTOR = 100.0
"""A measured state further from the plan than this many times the plan's own scale
(per state: the largest |x| along it plus its range, plus 1) is not used: the update
gives the fallback without running a QP."""

Status = namedview("Status", STATUS_FIELDS)
"""Named access to a ``status`` vector: ``Status(vector).fallback``."""


def status_columns(log) -> Status:
    """The fields of a logged ``status`` signal (K, 7), each a (K,) column:
    ``status_columns(log).solve_time[1:]``."""
    return Status(np.asarray(log, dtype=float).T)


class Decision(typing.NamedTuple):
    """What a policy's feedback returns: the input, the QP status, its next memory and what
    its state bounds did (`StateBoundStatus`; OFF for a law without them)."""

    u: np.ndarray
    status: QPStatus
    memory: object = None
    state_bounds: StateBoundStatus = StateBoundStatus.OFF


class Policy(abc.ABC):
    """The math of one control law, on the knots t_k = k h of a plan of `num_knots` knots.

    Subclasses implement `control` and may override `fallback`, `initial_memory`,
    `enter` and (setting ``prepares = True``) `prepare`. Memory objects are treated as
    immutable: return a new one instead of changing the one given.

    Args:
        num_states: Size of the measured state.
        u_min, u_max: Input bounds; every output is clamped into them.
        time_step: Control period h [s].
        num_knots: Knots of the plan; past the last one it is held.
        initial_input: The output before the first update (default u_min).
    """

    prepares: typing.ClassVar[bool] = False

    def __init__(self, *, num_states: int, u_min, u_max, time_step: float, num_knots: int,
                 initial_input=None):
        self.u_min = as_vector("u_min", u_min)
        self.u_max = as_vector("u_max", u_max, len(self.u_min))
        if np.any(self.u_min > self.u_max):
            raise ValueError(f"u_min={self.u_min.tolist()} exceeds u_max={self.u_max.tolist()}")
        self.num_states = int(num_states)
        self.num_inputs = len(self.u_min)
        self.time_step = require_positive("time_step", time_step)
        if int(num_knots) < 1:
            raise ValueError(f"num_knots must be >= 1, got num_knots={num_knots!r}")
        self.num_knots = int(num_knots)
        self.initial_input = (self.u_min.copy() if initial_input is None
                              else np.clip(as_vector("initial_input", initial_input, self.num_inputs),
                                           self.u_min, self.u_max))

    def knot_index(self, t: float) -> int:
        """The knot k with t_k <= t < t_{k+1}, held at N-1 past the horizon (and at 0 before
        it or for a non-finite t)."""
        if not math.isfinite(t):
            return 0 if t != math.inf else self.num_knots - 1
        k = int(np.floor(t / self.time_step + 1e-6))
        return min(max(k, 0), self.num_knots - 1)

    def initial_memory(self):
        """The memory at t_0 (None for a law without one)."""
        return None

    def enter(self, k: int, x: np.ndarray):
        """The memory when the law takes over at knot k with state x (a schedule's switch)."""
        return self.initial_memory()

    @abc.abstractmethod
    def control(self, k: int, x: np.ndarray, memory) -> Decision:
        """The feedback at knot k for the measured state x (finite)."""

    def fallback(self, k: int, memory) -> np.ndarray:
        """The input when `control` cannot be trusted (default u_min)."""
        return self.u_min.copy()

    def size_to_budget(self, budget: float | None) -> None:
        """Fits the work of one `control` to `budget` seconds of this machine (a real-time
        controller's), or restores the deterministic bound (None). Default: nothing to fit."""
        return None

    def trust_plan(self, x_plan: np.ndarray, factor: float = TRUST_FACTOR, *, valid=None) -> None:
        """Makes `admissible` refuse states further from x_plan[k] than `factor` times the
        plan's own scale (`trust_scale`) and, with `valid` (a problem's `valid_state`),
        states where the model does not hold; called once by the laws that follow a plan."""
        self._trust_states = np.asarray(x_plan, dtype=float)
        self._trust_bound = factor * trust_scale(self._trust_states)
        self._valid = valid

    def admissible(self, k: int, x: np.ndarray) -> bool:
        """Whether the (finite) measured state x at knot k is one the law can use: any state,
        or, after `trust_plan`, one inside the plan's trust region (and the model's)."""
        states = getattr(self, "_trust_states", None)
        if states is None:
            return True
        if not np.all(np.abs(x - states[k]) <= self._trust_bound):
            return False
        return self._valid is None or self._valid(x)

    def prepare(self, k: int, x: np.ndarray, u: np.ndarray, memory):
        """The memory the feedback at k + 1 uses, prepared from the state x measured and the
        input u applied at t_k (only called when ``prepares``)."""
        return memory

    def preparation(self, k: int, x: np.ndarray, u: np.ndarray, memory) -> Preparation | None:
        """`prepare` as a `Preparation` for a real-time worker thread, when the law has one
        (CII's compiled iteration); None (the default): the worker calls `prepare`."""
        return None

    def preparation_loops(self) -> tuple:
        """The compiled loops (`cofc_drake.kernels.compiler.CompiledLoops`) that the compiled
        jobs of `preparation` run on, known before the first one: a worker process is forked
        with a thread for each (default: none)."""
        return ()


class Preparation(abc.ABC):
    """A policy's `prepare`, made ready to run on a worker thread (`Policy.preparation`),
    whose result the feedback can take as soon as `done` says so: compiled code signals
    it (`cofc_drake.kernels.signals`), so the feedback need not wait for the worker to
    return to the interpreter, which the simulation thread may hold meanwhile."""

    @abc.abstractmethod
    def run(self) -> None:
        """Prepares (on the worker)."""

    @abc.abstractmethod
    def done(self) -> bool:
        """Whether `memory` is ready."""

    @abc.abstractmethod
    def memory(self):
        """The prepared memory, once `done`."""

    @property
    @abc.abstractmethod
    def seconds(self) -> float:
        """Wall time of the preparation [s], once `done`."""

    def compiled(self):
        """The compiled job (`cofc_drake.solvers.solver.CompiledIteration`) this preparation
        is, for a `CompiledPreparer`, which starts it without the interpreter; None (the
        default) when it runs on a thread of the interpreter only. Its `run` still prepares
        on such a thread (also after the compiled job declined)."""
        return None


def _taken(job: Preparation, memory):
    """(memory, pending, misses, seconds) of `_collect` for a finished job: its memory, or
    the previous `memory` should building it fail (as a failed preparation is dropped)."""
    try:
        return job.memory(), None, 0, job.seconds
    except _WORKER_FAILURES:
        return memory, None, 0, 0.0


def _run_on_worker(policy: Policy, *request):
    """What a worker thread runs: a `Preparation` (returned when it has run), or the
    policy's `prepare` on (k, x, u, memory)."""
    if len(request) == 1:
        request[0].run()
        return request[0]
    return policy.prepare(*request)


class ImmutableMemory:
    """A base for memory objects, which the `Policy` contract makes immutable: a copy of a
    Context shares them instead of copying them. (Drake copies the abstract state at every
    unrestricted update, by deepcopy for a Python object: 40-100 us for CII's plan on the
    UR10, twice a period.)"""

    def __deepcopy__(self, memo):
        return self


class _Request(tuple, ImmutableMemory):
    """(k, x, u) of an accepted feedback, for the preparation that follows it (never changed)."""


class _SegmentMemory(tuple, ImmutableMemory):
    """(segment, that segment's memory) of a `SchedulePolicy` (never changed: copies share it)."""


class _SegmentPreparation(Preparation):
    """A segment policy's `Preparation`, its memory tagged with the segment (`SchedulePolicy`)."""

    def __init__(self, index: int, inner: Preparation):
        self._index, self._inner = index, inner

    def run(self) -> None:
        self._inner.run()

    def done(self) -> bool:
        return self._inner.done()

    def compiled(self):
        return self._inner.compiled()

    def memory(self):
        return _SegmentMemory((self._index, self._inner.memory()))

    @property
    def seconds(self) -> float:
        return self._inner.seconds


class _Pending:
    """A preparation running on the worker, with its wall-clock deadline.

    Contexts are copied by deepcopy; a copy shares the running preparation.
    """

    def __init__(self, future: concurrent.futures.Future, deadline: float, job: Preparation | None = None,
                 request: tuple | None = None):
        self.future = future
        self.deadline = deadline
        self.job = job
        self.request = request  # (k, x, u, memory) of a compiled job a worker process runs

    def __deepcopy__(self, memo):
        return self


def trust_scale(x_plan: np.ndarray) -> np.ndarray:
    """Per state, the scale of a plan's states x (K, n): max |x| + range + 1."""
    x_plan = np.asarray(x_plan, dtype=float)
    return np.abs(x_plan).max(axis=0) + np.ptp(x_plan, axis=0) + 1.0


def _timed_prepare(policy: Policy, k, x, u, memory):
    start = time.perf_counter()
    prepared = policy.prepare(k, x, u, memory)
    return prepared, time.perf_counter() - start


_BACKUP_DELAY_PERIODS = 0.15
"""How long a real-time controller's second preparation thread leaves a request to the
first, in control periods (the ``backup_delay`` of `ThreadPreparer`, `CompiledPreparer` and
`ProcessPreparer`): with none, the interpreter's second thread took requests on the
simulation's core and the UR10's 50-knot runs missed 8-33 deadlines per run against 1-17
(benchmarks/bench_cii.py, alternated runs)."""

WORKERS = ("thread", "process")
"""Where a real-time preparation can run (`PolicyController`'s ``worker``)."""


def _shut_down(executor, processes=(), grace: float = 2.0) -> None:
    """Stops `executor` (a thread pool or a `ProcessPreparer`) without waiting for a
    preparation in flight. A forked worker gets
    `grace` seconds to leave, then is terminated: a child forked while another thread of the
    parent held a lock (a stream's, say) can hang on its way out, and a controller that has
    been closed must not leave a process behind."""
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        # The end is read from the process's sentinel, not from `is_alive`: the executor's
        # own thread may reap the child first, and `is_alive` then stays True for good.
        for signal_it in (None, process.terminate, process.kill):
            if signal_it is not None and not process_has_ended(process):
                signal_it()
            if process_has_ended(process, timeout=grace):
                break


def process_worker_available() -> bool:
    """Whether a preparation can run in a forked process here (Linux, macOS)."""
    return "fork" in multiprocessing.get_all_start_methods()


_WORKER_FAILURES = (ArithmeticError, ValueError, np.linalg.LinAlgError, concurrent.futures.CancelledError)


class PolicyController(LeafSystem):
    """Runs a `Policy` at its control period: ``estimated_state`` -> ``actuation``, ``status``.

    At every t_k the ``feedback`` event reads ``estimated_state`` and stores u_k, which
    ``actuation`` holds over [t_k, t_{k+1}). A non-finite state, a non-finite input or
    an exception of the policy's arithmetic gives the clamped fallback with fallback =
    1 on ``status``; the output is always inside [u_min, u_max]. A policy that prepares
    gets a second event, ``preparation``, at the same times, after the feedback.

    The policy's memory, the pending preparation and the last request are abstract
    state in the Context. This system holds a QP solver and is float-only.

    Args:
        policy: The law.
        mode: One of `MODES`. "deterministic" (the default): the preparation runs
            inline and no wall-clock budget applies, so the outputs depend on the inputs
            only. "realtime": the preparation runs on this controller's worker, with a
            `deadline`, and every feedback has a wall-clock `budget`; pair it with a
            Simulator paced at real time.
        worker: Where a real-time preparation runs: "thread" (the default: two threads of
            this process kept on different cores, sharing the interpreter with the
            simulation, the second taking a request only when the first has not within
            0.15 periods; `cofc_drake.controllers.thread_worker`; a policy's
            `Policy.preparation`, where it has one, is taken as soon as its compiled
            code signals it; the threads run under SCHED_FIFO just above the thread that
            makes the controller, `thread_worker.above_caller`, where the operating system
            allows it, see `preparation_priority`, and then a compiled job runs on a
            `CompiledPreparer`, two more threads that wait for it in compiled code, where
            the platform has futexes (Linux)) or "process" (a
            forked process, Linux and macOS, that inherits the policy and has its own
            interpreter, `cofc_drake.controllers.process_worker`: a compiled job of
            `Policy.preparation`, CII's iteration, runs on the child's threads that
            wait for it in compiled code, as a `CompiledPreparer`'s, its arrays copied
            through shared memory and nothing pickled, where the platform has futexes
            (Linux; they run under SCHED_FIFO where the operating system allows it, and
            a job they decline goes pickled to the child's `prepare`); any other
            preparation is pickled, its arrays through shared memory, which costs about
            0.4 ms per step on the UR10's 10- to 50-knot plans, both ways; see
            benchmarks/bench_cii.py). A process that cannot take the memory (it does
            not pickle) or dies is replaced by a thread, with a warning.
        deadline: Wall-clock budget of one preparation in real-time mode [s] (default:
            one control period). On a miss the feedback keeps the previous memory, adds
            one to ``deadline_misses`` and lets the late preparation finish (none other
            starts meanwhile; the first feedback after it finishes uses it).
        budget: Wall-clock budget of one feedback event in real-time mode [s] (default:
            one control period). A feedback over it outputs the fallback (fallback = 1)
            and adds one to ``budget_overruns``. Before any QP the measured state is
            checked (finite, and within the policy's trust region around its plan).
        clock: The wall clock of the real-time budget and deadline, a function returning
            seconds (default `time.perf_counter`); a test passes a fake one to make an
            update late without sleeping.

    Raises:
        ValueError: for a `deadline` or `budget` in deterministic mode, where no wall
            clock may change a result.

    .. pydrake_system::

        name: PolicyController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, policy: Policy, *, mode: str = "deterministic", deadline: float | None = None,
                 worker: str = "thread", budget: float | None = None,
                 clock: typing.Callable[[], float] = time.perf_counter):
        super().__init__()
        if not isinstance(policy, Policy):
            raise ValueError(f"policy must be a cofc_drake Policy, got {type(policy).__name__}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got mode={mode!r}")
        if worker not in WORKERS:
            raise ValueError(f"worker must be one of {WORKERS}, got worker={worker!r}")
        if worker == "process" and not process_worker_available():
            raise ValueError("worker='process' needs a platform that forks (Linux, macOS)")
        for name, value in (("deadline", deadline), ("budget", budget)):
            if value is None:
                continue
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {name}={value!r}")
            if mode != "realtime":
                raise ValueError(f"{name}={value!r} is a wall-clock limit, which only mode='realtime' has: "
                                 "in deterministic mode no wall clock may change a result")
        if not callable(clock):
            raise ValueError(f"clock must be a function returning seconds, got clock={clock!r}")
        self._policy = policy
        self._mode = mode
        self._clock = clock
        realtime = mode == "realtime"
        self._deadline = (float(deadline) if deadline is not None else policy.time_step) if realtime else None
        self._budget = (float(budget) if budget is not None else policy.time_step) if realtime else None
        policy.size_to_budget(self._budget)
        h = policy.time_step
        self._estimated_state = self.DeclareVectorInputPort("estimated_state", policy.num_states)
        self._actuation_index = self.DeclareDiscreteState(BasicVector(policy.initial_input.copy()))
        status0 = np.array([float(QPStatus.NOT_RUN), 0.0, 0.0, 0.0, 0.0, 0.0, float(StateBoundStatus.OFF)])
        self._status_index = self.DeclareDiscreteState(BasicVector(status0))
        # The memory in the cheapest state that holds it: none, a numeric vector (discrete
        # state, copied without Python), or any object (abstract state, deep-copied per event).
        initial = policy.initial_memory()
        self._memory_kind = ("none" if initial is None else
                             "vector" if isinstance(initial, np.ndarray) and initial.ndim == 1 else "object")
        if policy.prepares and self._memory_kind != "object":
            raise ValueError("a policy that prepares keeps its memory in an object, not "
                             f"{type(initial).__name__}")
        if self._memory_kind == "vector":
            self._memory_index = self.DeclareDiscreteState(BasicVector(initial.astype(float)))
        elif self._memory_kind == "object":
            self._memory_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._actuation = self.DeclareStateOutputPort("actuation", self._actuation_index)
        self._status = self.DeclareStateOutputPort("status", self._status_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(h, 0.0, self._feedback)
        self._executor, self._worker, self._processes = None, None, ()
        if policy.prepares:
            # (k, x, u) of an accepted feedback, for the preparation event that follows it
            self._request_index = self.DeclareAbstractState(AbstractValue.Make(None))
            self._pending_index = self.DeclareAbstractState(AbstractValue.Make(None))
            self.DeclarePeriodicUnrestrictedUpdateEvent(h, 0.0, self._preparation)
            if mode == "realtime":
                self._start_worker(worker)

    def _start_worker(self, worker: str) -> None:
        if worker == "process":  # forked now, not at the first deadline
            try:  # room for three times the first memory's arrays (a prepared plan adds its model)
                capacity = 3 * array_bytes(self._policy.initial_memory())
            except Exception:  # a memory that does not pickle fails at its first request instead
                capacity = 0
            self._executor = ProcessPreparer(self._policy.prepare, capacity=capacity,
                                             loops=self._policy.preparation_loops(),
                                             backup_delay=self._backup_delay(), priority=above_caller())
            self._processes = (self._executor.process,)
        else:
            policy = self._policy  # looked up at each call (not the controller: it must stay collectable)
            self._executor = ThreadPreparer(lambda *request: _run_on_worker(policy, *request),
                                            backup_delay=self._backup_delay(), priority=above_caller())
            self._processes = ()
        self._worker = worker
        self._compiled_workers = {}  # per compiled loops: its CompiledPreparer (thread worker only)
        # Only under SCHED_FIFO: on the default policy its threads missed as many deadlines as the
        # pool's, and one of them more (benchmarks/bench_cii.py, docs/comparisons.md).
        self._compiled_allowed = (FUTEX_AVAILABLE and isinstance(self._executor, ThreadPreparer)
                                  and self._executor.priority is not None)
        self._finalizer = weakref.finalize(self, _shut_down, self._executor, self._processes)

    def _backup_delay(self) -> float:
        return _BACKUP_DELAY_PERIODS * self._policy.time_step

    def _replace_process_worker(self, error: BaseException) -> None:
        warnings.warn(f"the preparation process failed ({type(error).__name__}: {error}); "
                      "preparing on a thread from now on", RuntimeWarning, stacklevel=2)
        self._finalizer.detach()
        _shut_down(self._executor, self._processes, grace=0.0)  # in an update: no waiting
        self._start_worker("thread")

    @property
    def worker_processes(self) -> tuple:
        """The forked processes of a ``worker="process"`` controller (empty otherwise)."""
        return self._processes if self._executor is not None else ()

    @property
    def preparation_priority(self) -> int | None:
        """The SCHED_FIFO priority of a real-time controller's preparation threads (a
        ``worker="process"`` one's: its child's compiled threads); None when there are none
        or they run under the policy of the thread that made the controller, usually the
        default one (the operating system refused the real-time one: it needs root,
        CAP_SYS_NICE or an ``rtprio`` limit)."""
        return getattr(self._executor, "priority", None)

    @property
    def worker(self) -> str | None:
        """Where real-time preparations run (one of `WORKERS`; None when inline)."""
        return self._worker if self._executor is not None else None

    def close(self) -> None:
        """Shuts the worker down (real-time mode): a worker process has ended when this
        returns (within a few seconds, however it was left). The controller runs no
        preparation on a worker afterwards."""
        if self._executor is not None:
            self._finalizer()
            for _, finalizer in self._compiled_workers.values():
                finalizer()
            self._compiled_workers = {}
            self._executor = None  # a pending preparation is dropped at the next feedback

    def _compiled_worker(self, loops) -> CompiledPreparer:
        """The `CompiledPreparer` of `loops`, started at its first job."""
        entry = self._compiled_workers.get(id(loops))
        if entry is None:
            worker = CompiledPreparer(loops, backup_delay=self._backup_delay(), priority=above_caller())
            entry = (worker, weakref.finalize(self, _shut_down, worker))
            self._compiled_workers[id(loops)] = entry
        return entry[0]

    @property
    def policy(self) -> Policy:
        return self._policy

    @property
    def events(self) -> tuple[str, ...]:
        """The periodic events this system declared, in the order they run at each t_k."""
        return ("feedback", "preparation") if self._policy.prepares else ("feedback",)

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def time_step(self) -> float:
        return self._policy.time_step

    @property
    def budget(self) -> float | None:
        """Wall-clock budget of one feedback event in real-time mode [s] (None in
        deterministic mode, which has none)."""
        return self._budget

    @property
    def deadline(self) -> float | None:
        """Wall-clock budget of one real-time preparation [s] (None in deterministic mode)."""
        return self._deadline

    def get_estimated_state_input_port(self):
        return self._estimated_state

    def get_actuation_output_port(self):
        return self._actuation

    def get_status_output_port(self):
        return self._status

    def memory(self, context):
        """The policy's memory in `context` (e.g. the plan CII follows; None for a law without)."""
        if self._memory_kind == "vector":
            return context.get_discrete_state(self._memory_index).get_value()
        if self._memory_kind == "object":
            return context.get_abstract_state(self._memory_index).get_value()
        return None

    def _set_memory(self, state, memory) -> None:
        if self._memory_kind == "vector":
            state.get_mutable_discrete_state().get_mutable_vector(self._memory_index).set_value(memory)
        elif self._memory_kind == "object":
            state.get_mutable_abstract_state(self._memory_index).set_value(memory)

    def pending(self, context) -> _Pending | None:
        """The preparation running on the worker in `context`, if any."""
        return context.get_abstract_state(self._pending_index).get_value() if self._policy.prepares else None

    def _feedback(self, context, state):
        clock = self._clock
        start = clock()
        policy = self._policy
        k = policy.knot_index(context.get_time())
        x = self._estimated_state.Eval(context)
        memory = stored = self.memory(context)
        misses, prepared_seconds = 0, 0.0
        if policy.prepares:
            pending = context.get_abstract_state(self._pending_index).get_value()
            if pending is not None:
                memory, pending, misses, prepared_seconds = self._collect(pending, memory)
                state.get_mutable_abstract_state(self._pending_index).set_value(pending)
        fallback, status, u, overruns, bounds = 0.0, QPStatus.SOLVED, None, 0, StateBoundStatus.OFF
        if np.isfinite(x).all() and policy.admissible(k, x):
            begin = clock()  # the wait for a preparation above has its own deadline
            try:
                u, status, next_memory, bounds = policy.control(k, x, memory)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                u = None
            if self._budget is not None and clock() - begin > self._budget:  # too late to be used
                u, overruns = None, 1
        if u is None or status != QPStatus.SOLVED or not np.isfinite(u).all():
            u = policy.fallback(k, memory)
            fallback = 1.0
            status = QPStatus.FAILED if status == QPStatus.SOLVED else status
            next_memory, bounds = memory, StateBoundStatus.OFF
        u = np.clip(u, policy.u_min, policy.u_max)
        if next_memory is not stored:
            self._set_memory(state, next_memory)
        if policy.prepares:
            request = _Request((k, x.copy(), u.copy())) if fallback == 0.0 else None
            state.get_mutable_abstract_state(self._request_index).set_value(request)
        previous = context.get_discrete_state(self._status_index).get_value()
        discrete = state.get_mutable_discrete_state()
        discrete.get_mutable_vector(self._actuation_index).set_value(u)
        discrete.get_mutable_vector(self._status_index).set_value(np.array(
            [float(status), fallback, clock() - start, previous[3] + misses, prepared_seconds,
             previous[5] + overruns, float(bounds)]))
        return EventStatus.Succeeded()

    def _collect(self, pending: _Pending, memory):
        """(memory, pending, misses, seconds) after waiting for a pending preparation until its
        deadline; a failed preparation is dropped (the previous memory stays)."""
        job = pending.job
        if job is not None and job.done():  # its worker may still wait for the interpreter
            return _taken(job, memory)
        try:
            remaining = max(pending.deadline - self._clock(), 0.0)
            prepared, seconds = pending.future.result(timeout=remaining)
        except concurrent.futures.TimeoutError:
            if job is not None and job.done():  # finished in time, its worker not yet back
                return _taken(job, memory)
            pending.deadline = self._clock() + self._deadline
            return memory, pending, 1, 0.0
        except DeclinedJobError:  # its Python path runs on the worker: a thread, or the process's `prepare`
            if self._executor is None:
                return memory, None, 0, 0.0
            if pending.request is None:
                retry = _Pending(self._executor.submit(job), pending.deadline, job)
            else:
                try:
                    retry = _Pending(self._executor.submit(*pending.request), pending.deadline)
                except concurrent.futures.BrokenExecutor as error:  # the process died
                    self._replace_process_worker(error)
                    return memory, None, 0, 0.0
            return self._collect(retry, memory)
        except _WORKER_FAILURES:
            return memory, None, 0, 0.0  # failed, or cancelled by `close`
        except Exception as error:  # the process died, or the memory did not pickle
            if self._executor is None:
                return memory, None, 0, 0.0  # the worker was closed under it
            if self._worker != "process":
                raise
            self._replace_process_worker(error)
            return memory, None, 0, 0.0
        if job is not None:
            return _taken(job, memory)
        return prepared, None, 0, seconds

    def _preparation(self, context, state):
        # runs after `_feedback` at the same time: it reads what the feedback wrote into `state`
        request = state.get_abstract_state().get_value(self._request_index).get_value()
        if request is None:
            return EventStatus.DidNothing()
        memory = state.get_abstract_state().get_value(self._memory_index).get_value()
        if self._executor is None:
            try:
                prepared, seconds = _timed_prepare(self._policy, *request, memory)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                return EventStatus.DidNothing()  # the next feedback uses the previous memory
            # reported only: in deterministic mode the prepared memory is used however long it took
            state.get_mutable_discrete_state().get_mutable_vector(self._status_index).SetAtIndex(4, seconds)
            state.get_mutable_abstract_state(self._memory_index).set_value(prepared)
            return EventStatus.Succeeded()
        if state.get_abstract_state().get_value(self._pending_index).get_value() is not None:
            return EventStatus.DidNothing()  # a late preparation is still running
        process = self._worker == "process"
        job = None
        if not process or self._executor.loops:
            try:
                job = self._policy.preparation(*request, memory)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                return EventStatus.DidNothing()  # the next feedback uses the previous memory
        compiled = job.compiled() if job is not None and (process or self._compiled_allowed) else None
        try:
            future = None
            if compiled is not None:
                future = (self._executor.submit_compiled(compiled) if process
                          else self._compiled_worker(compiled.loops).submit(compiled))
            if future is None:
                job = None if process else job  # a process runs `prepare` on the pickled request
                future = self._executor.submit(*((job,) if job is not None else (*request, memory)))
        except concurrent.futures.BrokenExecutor as error:  # the process died
            self._replace_process_worker(error)
            return self._preparation(context, state)
        except RuntimeError:  # the worker was shut down (`close`): prepare inline from now on
            self._executor = None
            return self._preparation(context, state)
        state.get_mutable_abstract_state(self._pending_index).set_value(
            _Pending(future, self._clock() + self._deadline, job,
                     (*request, memory) if process and job is not None else None))
        return EventStatus.Succeeded()


class SchedulePolicy(Policy):
    """The policies of a composite task's sub-problems, one after another.

    `segments` lists (problem, solution) in the order they run; segment i starts at
    the knot where segment i-1 ends. `make_policy(problem, solution)` builds one policy
    per distinct problem (by fingerprint). At a boundary the next segment's policy
    takes over through its `enter` (from its offline plan; RTI prepares its first
    window from the measured state). Checks that every segment has the first one's
    time step and bounds. The memory is (segment, that segment's memory).
    """

    def __init__(self, segments, *, make_policy):
        segments = list(segments)
        if not segments:
            raise ValueError("segments must list at least one (problem, solution)")
        first = segments[0][0]
        for i, (problem, _solution) in enumerate(segments):
            if not np.isclose(problem.time_step, first.time_step, rtol=1e-12, atol=0):
                raise ValueError(f"segment {i} has time step {problem.time_step}, "
                                 f"segment 0 has {first.time_step}")
            if not (np.array_equal(problem.u_min, first.u_min)
                    and np.array_equal(problem.u_max, first.u_max)):
                raise ValueError(f"segment {i} has other input bounds than segment 0")
        policies = {}
        self.entries: list[tuple[int, Policy]] = []  # (first knot, policy) per segment
        offset = 0
        for problem, solution in segments:
            key = problem.fingerprint()
            if key not in policies:
                policies[key] = make_policy(problem, solution)
            self.entries.append((offset, policies[key]))
            offset += problem.num_knots
        head = self.entries[0][1]
        super().__init__(num_states=head.num_states, u_min=head.u_min, u_max=head.u_max,
                         time_step=head.time_step, num_knots=offset, initial_input=head.initial_input)
        self.prepares = any(p.prepares for _, p in self.entries)

    def size_to_budget(self, budget):
        for policy in {id(p): p for _, p in self.entries}.values():
            policy.size_to_budget(budget)

    def preparation_loops(self) -> tuple:
        loops = (each for _, policy in self.entries for each in policy.preparation_loops())
        return tuple({id(each): each for each in loops}.values())

    def segment(self, k: int) -> int:
        """The segment that knot k (of the whole task) belongs to."""
        for i in range(len(self.entries) - 1, -1, -1):
            if k >= self.entries[i][0]:
                return i
        return 0

    def initial_memory(self):
        return _SegmentMemory((0, self.entries[0][1].initial_memory()))

    def control(self, k, x, memory) -> Decision:
        segment = self.segment(k)
        offset, policy = self.entries[segment]
        index, inner = memory
        if index != segment:  # a new sub-task: its own plan takes over
            inner = policy.enter(k - offset, x)
        decision = policy.control(k - offset, x, inner)
        return decision._replace(memory=_SegmentMemory((segment, decision.memory)))

    def admissible(self, k, x) -> bool:
        offset, policy = self.entries[self.segment(k)]
        return policy.admissible(k - offset, x)

    def fallback(self, k, memory) -> np.ndarray:
        segment = self.segment(k)
        offset, policy = self.entries[segment]
        index, inner = memory
        return policy.fallback(k - offset, inner if index == segment else policy.initial_memory())

    def prepare(self, k, x, u, memory):
        index, inner = memory
        offset, policy = self.entries[index]
        if not policy.prepares or k - offset + 1 >= policy.num_knots:
            return memory  # the next knot starts another segment (or none): nothing to prepare
        return _SegmentMemory((index, policy.prepare(k - offset, x, u, inner)))

    def preparation(self, k, x, u, memory):
        index, inner = memory
        offset, policy = self.entries[index]
        if not policy.prepares or k - offset + 1 >= policy.num_knots:
            return None
        job = policy.preparation(k - offset, x, u, inner)
        return None if job is None else _SegmentPreparation(index, job)
