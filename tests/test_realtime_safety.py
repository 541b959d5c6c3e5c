"""Real-time guarantees: bounded outputs, feedback again after bad input, budgets that hold.

The fuzz drives every controller of the registry through sequences of measured states
mixing states near the plan with extremes (1e300, 1e30, NaN, +-inf) and checks, at
every step: a finite output inside the bounds and, at the first good state after a bad
one, feedback again (no fallback). How long the updates take is measured by
``benchmarks/bench_fuzz.py``, not asserted here: this machine is shared. The wall-clock
budget of real-time mode is tested with an injected clock, and deterministic mode is
shown deaf to the clock.
"""

import gc
import itertools
import threading

import numpy as np
import pytest
from conftest import vsa_experiment_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from cofc_drake.controllers import (
    CONTROLLERS,
    ConstrainedFeedbackController,
    ConstrainedFeedbackPolicy,
    ControllerOptions,
    PolicyController,
    RealTimeIterationController,
    Status,
    UpdatedConstrainedFeedbackController,
    make_controller,
    make_plan,
)
from cofc_drake.controllers.rti import CONDITION_LIMIT, QP_ITERATIONS, REALTIME_OUTER_ITERATIONS, RtiMemory
from cofc_drake.qp import box_qp
from cofc_drake.qp.box_qp import QPStatus

NAMES = [*CONTROLLERS, "scheduled_cii", "scheduled_rti", "analytic_law"]
BAD = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e30]


@pytest.fixture(scope="module")
def short(vsa_scenario):
    return vsa_experiment_for(vsa_scenario, horizon=1.0, max_iterations=60)


@pytest.fixture(scope="module")
def plans(short):
    single = make_plan([(short.problem, short.solution)], solver=short.run.solver)
    double = make_plan([(short.problem, short.solution)] * 2, solver=short.run.solver)
    return single, double


def build(name, short, plans):
    options = ControllerOptions(cii_horizon_knots=30, rti_horizon_knots=20)
    if name == "analytic_law":
        return short.replace(controllers=options).make_controller("analytic_law")
    single, double = plans
    if name.startswith("scheduled_"):
        return make_controller(name.removeprefix("scheduled_"), double, options=options)
    return make_controller(name, single, options=options)


step = st.one_of(
    st.tuples(st.just("good"), st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4)),
    st.tuples(st.just("bad"), st.lists(st.sampled_from(BAD), min_size=1, max_size=4),
              st.integers(0, 3)),
)


@pytest.mark.parametrize("name", NAMES)
@given(steps=st.lists(step, min_size=8, max_size=25), start=st.integers(0, 60))
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_fuzz_bounded_finite_and_recovering(short, plans, name, steps, start):
    dut = build(name, short, plans)
    solution = short.solution
    h = solution.time_step
    context = dut.CreateDefaultContext()
    context.SetTime(start * h)  # also a late start
    port = dut.get_estimated_state_input_port()
    simulator = Simulator(dut, context)
    after_bad = False
    for i, entry in enumerate(steps):
        k = min(start + i, solution.num_knots - 1)
        x = solution.x[k].copy()
        if entry[0] == "good":
            x += np.asarray(entry[1])
        else:
            values, first = entry[1], entry[2]
            for j, value in enumerate(values):
                x[(first + j) % 4] = value
        port.FixValue(context, x)
        simulator.AdvanceTo((start + i + 0.5) * h)  # exactly the update at t_{start+i}
        u = dut.get_actuation_output_port().Eval(context)
        status = Status(dut.get_status_output_port().Eval(context))
        assert np.all(np.isfinite(u)) and np.all(u >= 0.0) and np.all(u <= 1.0), (name, i, x)
        if entry[0] == "good" and after_bad:
            assert status.fallback == 0.0, f"{name}: no feedback at the first good state after a bad one"
        after_bad = entry[0] == "bad"


@pytest.mark.parametrize("name", ["rti", "cii", "scheduled_rti", "scheduled_cii"])
def test_rti_and_cii_resume_feedback_after_nan_an_extreme_and_a_late_start(short, plans, name):
    """After NaN at knot 5 and 1e300 at knot 6, knot 7 is feedback again and so is every
    later knot; started at t = 0.5 s, the first update is feedback (RTI: on a window
    prepared for that knot, not the plan played open loop)."""
    solution = short.solution
    h = solution.time_step
    dut = build(name, short, plans)
    context = dut.CreateDefaultContext()
    port = dut.get_estimated_state_input_port()
    simulator = Simulator(dut, context)
    fallbacks = []
    for k in range(12):
        x = solution.x[k] + 0.01
        if k == 5:
            x[1] = np.nan
        if k == 6:
            x[0] = 1e300
        port.FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        fallbacks.append(Status(dut.get_status_output_port().Eval(context)).fallback)
    assert fallbacks == [0.0] * 5 + [1.0, 1.0] + [0.0] * 5
    late = build(name, short, plans)
    context = late.CreateDefaultContext()
    context.SetTime(0.5)
    late.get_estimated_state_input_port().FixValue(context, solution.x[50] + 0.01)
    Simulator(late, context).AdvanceTo(0.5 + 0.5 * h)
    assert Status(late.get_status_output_port().Eval(context)).fallback == 0.0
    if name == "rti":
        assert late.memory(context).window.start == 51  # prepared for the next knot


class FakeClock:
    """A wall clock a test moves: each reading adds `step` seconds, and `jump` once more."""

    def __init__(self, step: float = 1e-6):
        self.now, self.step, self.jump = 0.0, step, 0.0

    def __call__(self) -> float:
        self.now += self.step + self.jump
        self.jump = 0.0
        return self.now


def _late_on_first_update(dut, clock, seconds):
    """Makes the first `control` of `dut`'s policy take `seconds` on `clock`."""
    control, calls = dut.policy.control, itertools.count()

    def late_control(k, x, memory):
        if next(calls) == 0:
            clock.jump = seconds
        return control(k, x, memory)

    dut.policy.control = late_control


def test_a_realtime_overrun_gives_the_fallback_and_is_counted(short):
    """In real-time mode a feedback slower than its budget is not used: the clamped
    feed-forward, fallback = 1, budget_overruns + 1; the next update within budget is
    feedback again. The clock is injected: the update is late without any sleep."""
    solution = short.solution
    h = solution.time_step
    clock = FakeClock()
    dut = PolicyController(ConstrainedFeedbackPolicy(solution), mode="realtime", clock=clock)
    assert dut.budget == h
    _late_on_first_update(dut, clock, 1.5 * h)
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.5 * h)
    status = Status(dut.get_status_output_port().Eval(context))
    assert status.fallback == 1.0 and status.budget_overruns == 1.0
    assert status.solve_time >= 1.5 * h  # what the clock said, reported
    np.testing.assert_array_equal(dut.get_actuation_output_port().Eval(context), solution.u[0])
    simulator.AdvanceTo(1.5 * h)
    status = Status(dut.get_status_output_port().Eval(context))
    assert status.fallback == 0.0 and status.budget_overruns == 1.0


@pytest.mark.parametrize("name", ["ci", "cii", "rti"])
def test_deterministic_mode_is_deaf_to_the_wall_clock(short, plans, name):
    """The same controller, once with a clock on which the first update takes an hour and
    every preparation a minute, gives the same outputs and memory bit for bit as with the
    real clock; only the reported wall times differ, and no overrun is counted."""
    solution = short.solution
    h = solution.time_step
    outputs = []
    for slow in (False, True):
        dut = build(name, short, plans)
        assert dut.mode == "deterministic" and dut.budget is None and dut.deadline is None
        if slow:
            clock = FakeClock(step=60.0)
            dut = PolicyController(dut.policy, clock=clock)
            _late_on_first_update(dut, clock, 3600.0)
        context = dut.CreateDefaultContext()
        simulator = Simulator(dut, context)
        trace = []
        for k in range(6):
            dut.get_estimated_state_input_port().FixValue(context, solution.x[k] + 0.01)
            simulator.AdvanceTo((k + 0.5) * h)
            status = Status(dut.get_status_output_port().Eval(context))
            trace.append(np.concatenate([dut.get_actuation_output_port().Eval(context),
                                         [status.qp_status, status.fallback, status.budget_overruns]]))
            if slow and k == 0:
                assert status.solve_time >= 3600.0
        outputs.append(np.array(trace))
    np.testing.assert_array_equal(outputs[0], outputs[1])
    assert np.all(outputs[1][:, -2:] == 0.0)  # feedback at every knot, no overrun


def test_wall_clock_limits_are_refused_in_deterministic_mode(short):
    solution = short.solution
    with pytest.raises(ValueError, match="budget=0.01 is a wall-clock limit"):
        ConstrainedFeedbackController(solution, budget=0.01)
    with pytest.raises(ValueError, match="deadline=0.01 is a wall-clock limit"):
        UpdatedConstrainedFeedbackController(short.problem, solution=solution, deadline=0.01)
    with pytest.raises(ValueError, match="clock must be a function"):
        PolicyController(ConstrainedFeedbackPolicy(solution), mode="realtime", clock=0.0)


def test_non_finite_times_map_to_the_plans_ends(plans):
    policy = make_controller("ci", plans[0], options=ControllerOptions()).policy
    assert policy.knot_index(float("nan")) == 0 and policy.knot_index(-float("inf")) == 0
    assert policy.knot_index(float("inf")) == policy.num_knots - 1


@pytest.fixture(scope="module")
def near_singularity(vsa_scenario):
    """The case study with T = 2 s and 40 offline iterations, and a measured state at t = 1.39 s
    with z just past the model's singularity 1/eps (where a QP on RTI's window can take
    minutes)."""
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=40)
    plan = make_plan([(experiment.problem, experiment.solution)],
                     solver=experiment.run.solver)
    return experiment, plan, np.array([1.382, 0.367, 2.089, -0.261])


def _counted(policy):
    """Wraps an RTI policy so that it records the QP solves (iterations, from inside `control`)
    and the windows built inside `control`; returns the record. A window is counted when the
    thread that builds it is inside `control`: in real-time mode a late preparation builds its
    window on the worker's thread while the next feedback runs, and that one is not."""
    record = {"iterations": [], "windows_in_control": 0, "in_control": None}
    make_qp, make_bounded_qp, window, control = policy.qp, policy.bounded_qp, policy.window, policy.control

    def counted(solver):
        if not getattr(solver, "counted", False):
            solve = solver.solve

            def counted_solve(*args, **kwargs):
                result = solve(*args, **kwargs)
                record["iterations"].append(result.iterations)
                return result

            solver.solve, solver.counted = counted_solve, True
        return solver

    def qp(size):
        return counted(make_qp(size))

    def bounded_qp(size, num_rows):  # a window with state rows (a problem with state bounds)
        return counted(make_bounded_qp(size, num_rows))

    def counted_window(*args, **kwargs):
        record["windows_in_control"] += record["in_control"] == threading.get_ident()
        return window(*args, **kwargs)

    def counted_control(*args):
        record["in_control"] = threading.get_ident()
        try:
            return control(*args)
        finally:
            record["in_control"] = None

    policy.qp, policy.bounded_qp = qp, bounded_qp
    policy.window, policy.control = counted_window, counted_control
    return record


def test_rti_solves_no_qp_on_a_degenerate_window_and_takes_the_cheap_path(near_singularity):
    """The window prepared at the state past the singularity has a Hessian that is not
    positive definite: the feedback on it runs CI's cQP, solves no condensed QP and gives
    a bounded input."""
    experiment, plan, x = near_singularity
    policy = make_controller("rti", plan, options=ControllerOptions(rti_horizon_knots=20)).policy
    window = policy.window(139, experiment.solution.u[139:], x)
    assert window.degenerate and not window.spread <= CONDITION_LIMIT
    record = _counted(policy)
    u, status, memory, _ = policy.control(139, x, RtiMemory(window))
    assert record["iterations"] == [] and status == QPStatus.SOLVED
    cheap = ConstrainedFeedbackPolicy(experiment.solution).control(139, x, None).u
    np.testing.assert_array_equal(u, cheap)
    assert memory.step is None  # the next preparation builds a window from the measured state
    # the windows of the case study's own run are far from the limit (measured: 8.6e7 at most)
    assert policy.window(0, experiment.solution.u, experiment.solution.x[0]).spread < 1e-4 * CONDITION_LIMIT


@pytest.mark.parametrize("mode", ["deterministic", "realtime"])
def test_rti_near_the_singularity_stays_bounded_in_work_and_recovers(near_singularity, mode):
    """States with z across [1.2, 2.3] (short of the model's limit z = 1.5, past it, past the
    singularity z = 2) mixed with states on the plan: every output finite and inside the
    bounds, every condensed QP one attempt within `QP_ITERATIONS`, no window built inside a
    feedback, the fallback at every state where the model does not hold, and feedback at
    every state on the plan (the first after a bad one included). In real time too, with a
    budget of 100 periods: no update overruns it (the 10 ms period's figures are
    ``benchmarks/bench_fuzz.py``'s; this machine is shared)."""
    experiment, plan, singular = near_singularity
    solution = experiment.solution
    h = solution.time_step
    rti = make_controller("rti", plan, options=ControllerOptions(rti_horizon_knots=20))
    dut = rti if mode == "deterministic" else PolicyController(rti.policy, mode="realtime", budget=100 * h)
    record = _counted(rti.policy)
    rng = np.random.default_rng(7)
    context = dut.CreateDefaultContext()
    start = 120
    context.SetTime(start * h)
    simulator = Simulator(dut, context)
    port = dut.get_estimated_state_input_port()
    kinds = []
    for i in range(45):
        k = start + i
        near = i % 3 == 1
        if near:
            x = singular + rng.uniform(-0.15, 0.15, 4)
            x[2] = rng.uniform(1.2, 2.3)
        else:
            x = solution.x[k] + rng.uniform(-0.01, 0.01, 4)
        port.FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        u = dut.get_actuation_output_port().Eval(context)
        status = Status(dut.get_status_output_port().Eval(context))
        assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0)), (i, x)
        assert status.budget_overruns == 0.0, (i, x, status.solve_time)
        modelled = experiment.problem.valid_state(x)
        if not near:
            assert status.fallback == 0.0, (i, x)
        if not modelled:
            assert status.fallback == 1.0, (i, x)
        kinds.append("plan" if not near else "modelled" if modelled else "not modelled")
    assert {"modelled", "not modelled"} <= set(kinds)  # both kinds of state near the singularity
    assert record["windows_in_control"] == 0
    assert record["iterations"] and max(record["iterations"]) <= QP_ITERATIONS


@pytest.mark.parametrize("name", ["rti", "cii"])
def test_a_state_where_the_model_does_not_hold_gives_the_fallback_then_feedback(near_singularity, name):
    """z = 2.089 lies inside the plan's trust region but past the joint's singularity: the
    laws that evaluate the model online do not use it (fallback), and the next state on the
    plan is feedback again."""
    experiment, plan, singular = near_singularity
    solution = experiment.solution
    h = solution.time_step
    dut = make_controller(name, plan, options=ControllerOptions(rti_horizon_knots=20, cii_horizon_knots=30))
    policy = dut.policy
    assert np.all(np.abs(singular - solution.x[139]) <= policy._trust_bound)  # the plan's region admits it
    assert not experiment.problem.valid_state(singular) and not policy.admissible(139, singular)
    context = dut.CreateDefaultContext()
    context.SetTime(138 * h)
    simulator = Simulator(dut, context)
    fallbacks = []
    for k, x in ((138, solution.x[138]), (139, singular), (140, solution.x[140]), (141, solution.x[141])):
        dut.get_estimated_state_input_port().FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        fallbacks.append(Status(dut.get_status_output_port().Eval(context)).fallback)
    assert fallbacks == [0.0, 1.0, 0.0, 0.0]


def test_rti_takes_the_cheap_path_when_its_prediction_leaves_the_model(near_singularity):
    """A valid state (z = 1.45) whose spring is moving fast towards the singularity: the
    window's prediction crosses z = 1.5, so no QP is solved on it and CI's cQP answers."""
    experiment, plan, _ = near_singularity
    policy = make_controller("rti", plan, options=ControllerOptions(rti_horizon_knots=20)).policy
    x = np.array([0.3, 0.0, 1.45, 3.0])
    assert experiment.problem.valid_state(x)
    window = policy.window(100, experiment.solution.u[100:], x)
    assert not window.modelled and window.degenerate
    assert not all(experiment.problem.valid_state(state) for state in window.x)
    record = _counted(policy)
    u, status, _, _ = policy.control(100, x, RtiMemory(window))
    assert record["iterations"] == [] and status == QPStatus.SOLVED
    np.testing.assert_array_equal(u, ConstrainedFeedbackPolicy(experiment.solution).control(100, x, None).u)


def _counted_schedule(dut):
    """`_counted` on every segment's RTI policy of a scheduled controller, one record."""
    records = [_counted(policy) for _, policy in dut.policy.entries]
    return records


@pytest.mark.parametrize("mode", ["deterministic", "realtime"])
def test_rti_on_the_ur10_is_bounded_and_recovers(ur10_experiment, mode):
    """The UR10's scheduled RTI (nT = 50, 1 ms period) fed states on the plan, far from it
    (0.5 rad, inside the trust region), non-finite and extreme ones, across the first switch
    of sub-task: outputs finite and inside the torque bounds, no window built inside a
    feedback, every QP within its cap, and feedback at every state on the plan, the first
    after a bad one included (a far state may give the fallback: its QP can reach the cap).
    In real time with a budget of 1000 periods (the period's own figures are
    ``benchmarks/bench_fuzz.py``'s)."""
    experiment = ur10_experiment
    plan = experiment.plan
    h = plan.solution.time_step
    rti = experiment.make_controller("rti")
    dut = rti if mode == "deterministic" else PolicyController(rti.policy, mode="realtime", budget=1000 * h)
    records = _counted_schedule(rti)
    u_min, u_max = plan.solution.u_min, plan.solution.u_max
    rng = np.random.default_rng(3)
    switch = plan.segments[0][1].num_knots
    start = switch - 12
    context = dut.CreateDefaultContext()
    context.SetTime(start * h)
    simulator = Simulator(dut, context)
    port = dut.get_estimated_state_input_port()
    kinds = ["plan", "far", "plan", "nan", "plan", "huge", "huge", "plan", "plan", "far", "far", "plan"] * 2
    for i, kind in enumerate(kinds):
        k = start + i
        x = plan.solution.x[k] + rng.uniform(-1e-3, 1e-3, 12)
        if kind == "far":
            x[:6] += rng.choice([-0.5, 0.5], 6)
        if kind == "nan":
            x[rng.integers(12)] = np.nan
        if kind == "huge":
            x[rng.integers(12)] = rng.choice([1e300, -1e30, np.inf])
        port.FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        u = dut.get_actuation_output_port().Eval(context)
        status = Status(dut.get_status_output_port().Eval(context))
        assert np.all(np.isfinite(u)) and np.all((u >= u_min) & (u <= u_max)), (i, kind)
        if kind == "plan":
            assert status.fallback == 0.0, (i, kind, status)
        if kind in ("nan", "huge"):
            assert status.fallback == 1.0, (i, kind)
        assert status.budget_overruns == 0.0, (i, kind, status.solve_time)
    assert sum(r["windows_in_control"] for r in records) == 0
    iterations = [n for r in records for n in r["iterations"]]
    assert iterations and max(iterations) <= QP_ITERATIONS


def test_rti_leaves_a_fallback_at_the_next_good_state_without_building_a_window_there(short, plans):
    """After a NaN at knot 5: knot 6 is feedback on the cheap path (no window built in the
    feedback), its preparation builds the window of knot 7, and from knot 7 on RTI runs on its
    own windows again."""
    solution = short.solution
    h = solution.time_step
    dut = build("rti", short, plans)
    record = _counted(dut.policy)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    starts, fallbacks = [], []
    for k in range(10):
        x = solution.x[k] + 0.01
        if k == 5:
            x[1] = np.nan
        dut.get_estimated_state_input_port().FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        fallbacks.append(Status(dut.get_status_output_port().Eval(context)).fallback)
        starts.append(dut.memory(context).window.start)
    assert fallbacks == [0.0] * 5 + [1.0] + [0.0] * 4
    assert starts == [k + 1 for k in range(5)] + [5, 7, 8, 9, 10]
    assert record["windows_in_control"] == 0


def test_rti_keeps_one_qp_solver_whatever_the_number_of_window_sizes(short):
    """With the window to the horizon every step has another QP size; the solvers of the sizes
    passed are released, so memory does not grow with the steps."""
    solution = short.solution
    h = solution.time_step
    dut = RealTimeIterationController(short.problem, solution=solution)  # horizon_knots=None
    gc.collect()
    before = len(box_qp._LIVE_SOLVERS)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0])
    simulator.AdvanceTo(30.5 * h)
    gc.collect()
    assert Status(dut.get_status_output_port().Eval(context)).fallback == 0.0
    assert len(box_qp._LIVE_SOLVERS) - before <= 1


def test_rtis_qp_is_sized_to_a_real_time_budget(ur10_experiment):
    """On the UR10 (300 variables), a real-time budget of one 1 ms period leaves RTI at most
    `REALTIME_OUTER_ITERATIONS` outer iterations, or none at all when a QP's set-up alone
    does not fit (then no QP is solved and no window built: every feedback is the cheap
    path, never the fallback at a state on the plan); a budget of one second leaves it a QP;
    a deterministic controller on the same policy has the deterministic caps again."""
    experiment = ur10_experiment
    plan = experiment.plan
    h = plan.solution.time_step
    policy = experiment.make_controller("rti").policy
    inner = [p for _, p in policy.entries]
    assert all((p.qp_iterations, p.qp_inner_iterations) == (QP_ITERATIONS, None) for p in inner)
    dut = PolicyController(policy, mode="realtime")
    assert dut.budget == h
    caps = {p.qp_iterations for p in inner}
    assert all(0 <= cap <= REALTIME_OUTER_ITERATIONS for cap in caps)
    records = _counted_schedule(dut)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    rng = np.random.default_rng(5)
    statuses = []
    for k in range(8):
        x = plan.solution.x[k].copy()
        x[:6] += rng.choice([-0.5, 0.5], 6) if k % 2 else 0.0
        dut.get_estimated_state_input_port().FixValue(context, x)
        simulator.AdvanceTo((k + 0.5) * h)
        u = dut.get_actuation_output_port().Eval(context)
        assert np.all(np.isfinite(u)) and np.all((u >= plan.solution.u_min) & (u <= plan.solution.u_max))
        statuses.append(Status(dut.get_status_output_port().Eval(context)))
    solved = [n for r in records for n in r["iterations"]]
    assert max(solved, default=0) <= max(caps)
    if caps == {0}:
        assert not solved
        # the cheap path, not the fallback; but an update over its one-period budget (a
        # loaded machine) is the fallback by design, and says so in budget_overruns
        overruns = [0.0] + [status.budget_overruns for status in statuses]
        for k, status in enumerate(statuses):
            assert status.fallback == 0.0 or overruns[k + 1] > overruns[k], f"update {k}: {status}"
    dut.close()
    generous = PolicyController(policy, mode="realtime", budget=1.0)
    assert all(p.qp_iterations >= 1 for p in inner)
    generous.close()
    PolicyController(policy)  # deterministic again
    assert all((p.qp_iterations, p.qp_inner_iterations) == (QP_ITERATIONS, None) for p in inner)
