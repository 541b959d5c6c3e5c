"""Controllers as Drake systems: structure, the unperturbed optimum, safety under bad input."""

import dataclasses
import os
import signal
import threading
import time

import numpy as np
import pytest
from conftest import vsa_experiment_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from cofc_drake.controllers import (
    STATUS_FIELDS,
    AnalyticStiffnessLaw,
    ConstrainedFeedbackController,
    FeedforwardController,
    GatedLinearFeedbackController,
    RealTimeIterationController,
    RiccatiConstrainedFeedbackController,
    SaturatedLinearFeedbackController,
    ScheduledRealTimeIterationController,
    ScheduledUpdatedController,
    Status,
    UpdatedConstrainedFeedbackController,
    lqr_gains,
    riccati_coefficients,
    status_columns,
)
from cofc_drake.controllers.base import Decision, Policy, PolicyController, process_has_ended
from cofc_drake.controllers.process_worker import ProcessPreparer
from cofc_drake.controllers.thread_worker import above_caller
from cofc_drake.qp.box_qp import BoxQPResult, QPStatus


@pytest.fixture(scope="module")
def short_experiment(vsa_scenario):
    return vsa_experiment_for(vsa_scenario, horizon=3.0, max_iterations=200)


@pytest.fixture(scope="module")
def short_solved(short_experiment):
    return short_experiment.problem, short_experiment.solution


def all_controllers(problem, solution):
    return {
        "feedforward": FeedforwardController(solution),
        "gated": GatedLinearFeedbackController(solution),
        "ci": ConstrainedFeedbackController(solution),
        "cii": UpdatedConstrainedFeedbackController(problem, solution=solution),
        "analytic": AnalyticStiffnessLaw(time_step=solution.time_step),
        "saturated": SaturatedLinearFeedbackController(
            solution, gains=lqr_gains(problem, solution)),
        "scheduled_cii": ScheduledUpdatedController([(problem, solution), (problem, solution)],
                                                    max_horizon_knots=20),
        "rti": RealTimeIterationController(problem, solution=solution, horizon_knots=20),
        "scheduled_rti": ScheduledRealTimeIterationController(
            [(problem, solution), (problem, solution)], horizon_knots=10),
        "riccati_cqp": RiccatiConstrainedFeedbackController(
            solution, coefficients=riccati_coefficients(problem, solution)),
    }


def test_ports_and_sizes(short_solved):
    problem, solution = short_solved
    for name, dut in all_controllers(problem, solution).items():
        assert dut.num_input_ports() == 1, name
        assert dut.get_input_port(0).get_name() == "estimated_state"
        assert dut.get_estimated_state_input_port().size() == 4
        assert [dut.get_output_port(i).get_name() for i in range(2)] == ["actuation", "status"]
        assert dut.get_actuation_output_port().size() == 1
        assert dut.get_status_output_port().size() == len(STATUS_FIELDS)
        assert Status.get_fields() == STATUS_FIELDS
        assert not dut.HasAnyDirectFeedthrough(), name  # ZOH output: no algebraic loop
        assert dut.time_step == pytest.approx(0.01)


def test_unperturbed_feedforward_reproduces_x_opt(vsa_experiment, vsa_responses):
    """Tolerance: the simulator integrates at accuracy 1e-9 with RK5 while x_opt is the RK4
    map; RK4's local error on the actuator is about 3e-8 (test_dynamics) and the plant is
    stable, so over 1000 steps the states differ by well under 1e-5."""
    log = vsa_responses["baseline_unperturbed"]
    solution = vsa_experiment.solution
    assert len(log.t) == solution.num_knots + 1
    np.testing.assert_allclose(log.t, solution.t, atol=1e-12)
    np.testing.assert_allclose(log.x, solution.x, atol=1e-5)
    np.testing.assert_allclose(log.u[1:], solution.u)  # sample k holds u_{k-1}
    assert vsa_experiment.case.cost(vsa_experiment, log) == pytest.approx(solution.cost, rel=1e-4)


@pytest.mark.parametrize("controller", ["ci", "cii"])
def test_unperturbed_feedback_stays_near_zero_and_cost_at_optimum(short_experiment, controller):
    solution = short_experiment.solution
    log = short_experiment.simulate(controller, perturbed=False)
    feedback = log.u[1:, 0] - solution.u[:, 0]
    # The only dx is the RK5-vs-RK4 mismatch (< 1e-6); the feedback it causes is tiny
    # except where the cQP Hessian is at its floor and u_opt is interior (switch knots).
    assert np.median(np.abs(feedback)) < 1e-9
    assert np.mean(np.abs(feedback) > 1e-3) < 0.01
    assert short_experiment.case.cost(short_experiment, log) == pytest.approx(solution.cost, rel=1e-3)
    assert np.all(status_columns(log.status).fallback[1:] == 0)  # no fallback


def _update_once(dut, x, t):
    context = dut.CreateDefaultContext()
    context.SetTime(t)
    dut.get_estimated_state_input_port().FixValue(context, x)
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(t + 0.5 * dut.time_step)  # exactly one periodic update, the one at t
    return (dut.get_actuation_output_port().Eval(context).copy(),
            dut.get_status_output_port().Eval(context).copy())


finite_or_not = st.one_of(st.floats(-1e12, 1e12), st.sampled_from([np.nan, np.inf, -np.inf, 1e300]))


@pytest.mark.parametrize("name", ["feedforward", "gated", "ci", "cii", "analytic", "saturated",
                                  "scheduled_cii", "rti", "riccati_cqp", "scheduled_rti"])
@given(x=st.lists(finite_or_not, min_size=4, max_size=4), knot=st.integers(0, 400))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_output_is_finite_and_bounded_whatever_the_input(short_solved, name, x, knot):
    problem, solution = short_solved
    dut = all_controllers(problem, solution)[name]
    u, status = _update_once(dut, np.array(x), knot * solution.time_step)
    assert np.all(np.isfinite(u)) and np.all(u >= 0.0) and np.all(u <= 1.0)
    assert np.all(np.isfinite(status))
    if not np.all(np.isfinite(x)):
        assert Status(status).fallback == 1.0  # fallback reported
        if name != "analytic":
            k = min(knot, solution.num_knots - 1)
            np.testing.assert_array_equal(u, np.clip(solution.u[k], 0, 1))


def test_qp_failure_falls_back_to_clamped_feedforward(short_solved, monkeypatch):
    _, solution = short_solved
    dut = ConstrainedFeedbackController(solution)
    monkeypatch.setattr(dut.policy._qp, "solve",
                        lambda *a, **kw: BoxQPResult(np.array([5.0]), QPStatus.FAILED, 0, 0.0))
    u, status = _update_once(dut, solution.x[10], 10 * solution.time_step)
    np.testing.assert_array_equal(u, solution.u[10])
    assert Status(status).qp_status == QPStatus.FAILED and Status(status).fallback == 1.0


def test_past_the_horizon_the_last_knot_is_held(short_solved):
    _, solution = short_solved
    u, _ = _update_once(FeedforwardController(solution), solution.x[-1], solution.t[-1] + 1.0)
    np.testing.assert_array_equal(u, solution.u[-1])
    u_ci, status = _update_once(ConstrainedFeedbackController(solution), solution.x[-2],
                                solution.t[-1] + 1.0)
    np.testing.assert_allclose(u_ci, solution.u[-1], atol=1e-9)
    assert status[1] == 0.0


def test_ci_feedback_is_the_cqp_solution(short_solved, rng):
    """Against the closed form of the one-input box QP, at random states and knots."""
    _, solution = short_solved
    dut = ConstrainedFeedbackController(solution)
    for _ in range(20):
        k = int(rng.integers(0, solution.num_knots))
        x = solution.x[k] + rng.normal(scale=0.05, size=4)
        u, _ = _update_once(dut, x, k * solution.time_step)
        b = solution.feedback_gain[k] @ (x - solution.x[k]) + solution.gradient[k]
        expected = np.clip(solution.u[k] - b / solution.hessian[k, 0, 0], 0.0, 1.0)
        np.testing.assert_allclose(u, expected, atol=1e-12)


def test_gated_feedback_acts_only_where_u_opt_is_interior(short_solved, rng):
    _, solution = short_solved
    dut = GatedLinearFeedbackController(solution)
    interior = np.flatnonzero((solution.u[:, 0] > 1e-6) & (solution.u[:, 0] < 1 - 1e-6))
    assert dut.interior_fraction == pytest.approx(len(interior) / solution.num_knots)
    saturated = np.setdiff1d(np.arange(solution.num_knots), interior)
    for k in rng.choice(saturated, 10):
        u, _ = _update_once(dut, solution.x[k] + 0.1, k * solution.time_step)
        np.testing.assert_array_equal(u, solution.u[k])


def test_scheduled_cii_switches_to_the_next_segments_plan(short_solved):
    """Two segments: inside each, the plan is that segment's; at the boundary it restarts from
    the next segment's offline solution, re-optimised from the measured state."""
    problem, solution = short_solved
    dut = ScheduledUpdatedController([(problem, solution), (problem, solution)])
    n = solution.num_knots
    context = dut.CreateDefaultContext()
    h = solution.time_step
    # measured exactly on the second segment's plan at its first knot: the cQP returns its u_0
    context.SetTime(n * h)
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0])
    Simulator(dut, context).AdvanceTo((n + 0.5) * h)
    np.testing.assert_allclose(dut.get_actuation_output_port().Eval(context), solution.u[0], atol=1e-9)
    segment, cii_memory = dut.memory(context)
    assert segment == 1 and cii_memory.plan.start_knot == 1  # local knots of segment 2
    # one step before the boundary it is still on the first segment's last knot
    context = dut.CreateDefaultContext()
    context.SetTime((n - 1) * h)
    dut.get_estimated_state_input_port().FixValue(context, solution.x[n - 1])
    Simulator(dut, context).AdvanceTo((n - 0.5) * h)
    assert dut.memory(context)[0] == 0
    np.testing.assert_allclose(dut.get_actuation_output_port().Eval(context), solution.u[n - 1], atol=1e-6)


def test_cii_prepares_at_tk_for_tk_plus_1(short_solved):
    """The plan used at t_1 is predicted from the state measured at t_0 (one-step latency)."""
    problem, solution = short_solved
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution)
    context = dut.CreateDefaultContext()
    x_measured = solution.x[0] + np.array([0.02, -0.01, 0.0, 0.0])
    dut.get_estimated_state_input_port().FixValue(context, x_measured)
    Simulator(dut, context).AdvanceTo(0.5 * solution.time_step)
    u0 = dut.get_actuation_output_port().Eval(context)
    prepared = dut.memory(context)
    assert prepared.plan.start_knot == 1
    assert len(prepared.plan.u) == solution.num_knots - 1
    np.testing.assert_allclose(prepared.plan.x[0], problem.dynamics.step(x_measured, u0), atol=1e-14)
    # At dx = 0 against the new plan, the cQP returns the plan's own first input.
    b = prepared.plan.gradient[0]
    h = prepared.plan.hessian[0, 0, 0]
    assert np.clip(prepared.plan.u[0] - b / h, 0, 1) == pytest.approx(prepared.plan.u[0][0], abs=1e-9)


def test_cii_rejects_a_solution_of_another_problem(short_solved, vsa_solved):
    problem, _ = short_solved
    _, other = vsa_solved
    with pytest.raises(ValueError, match="different problem"):
        UpdatedConstrainedFeedbackController(problem, solution=other)
    with pytest.raises(ValueError, match="iterations=0"):
        UpdatedConstrainedFeedbackController(problem, solution=short_solved[1], iterations=0)


def test_cii_realtime_mode_counts_missed_deadlines(short_solved):
    """With a deadline no preparation can meet, every update after the first misses it
    and the controller keeps playing the previous plan; a generous deadline misses none."""
    problem, solution = short_solved
    strict = UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=1e-9,
                                                  budget=60.0)  # the feedback never over budget here
    # the preparation held until the run is over, so that no scheduling (a loaded machine)
    # can let it finish between two updates
    gate, prepare = threading.Event(), strict.policy.prepare
    strict.policy.prepare = lambda *args: (gate.wait(60.0), prepare(*args))[1]
    context = strict.CreateDefaultContext()
    strict.get_estimated_state_input_port().FixValue(context, solution.x[0])
    Simulator(strict, context).AdvanceTo(5.5 * solution.time_step)
    status = strict.get_status_output_port().Eval(context)
    gate.set()
    assert Status(status).deadline_misses == 5  # updates at t_1..t_5 found their preparation unfinished
    assert status[1] == 0.0
    assert strict.memory(context).plan.start_knot == 0  # still the offline plan
    strict.close()
    patient = UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=60.0,
                                                   budget=60.0)
    context = patient.CreateDefaultContext()
    patient.get_estimated_state_input_port().FixValue(context, solution.x[0])
    Simulator(patient, context).AdvanceTo(5.5 * solution.time_step)
    assert Status(patient.get_status_output_port().Eval(context)).deadline_misses == 0
    deterministic = UpdatedConstrainedFeedbackController(problem, solution=solution)
    context_d = deterministic.CreateDefaultContext()
    deterministic.get_estimated_state_input_port().FixValue(context_d, solution.x[0])
    Simulator(deterministic, context_d).AdvanceTo(5.5 * solution.time_step)
    np.testing.assert_allclose(patient.get_actuation_output_port().Eval(context),
                               deterministic.get_actuation_output_port().Eval(context_d), atol=1e-12)
    with pytest.raises(ValueError, match="mode='fast'"):
        UpdatedConstrainedFeedbackController(problem, solution=solution, mode="fast")
    with pytest.raises(ValueError, match="deadline=-1"):
        UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=-1)


def test_cii_realtime_mode_lets_a_late_preparation_finish_instead_of_queueing_more(short_solved):
    """A miss keeps the running preparation (no second one is queued behind it); the first
    update after it finishes uses its plan."""
    problem, solution = short_solved
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=1e-9)
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0])
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(1.5 * solution.time_step)  # t_0 starts a preparation, t_1 misses it
    first = dut.pending(context)
    simulator.AdvanceTo(2.5 * solution.time_step)
    second = dut.pending(context)
    assert first is not None and second is not None
    if not first.future.done():  # still running at t_2: the same preparation, not a new one
        assert second.future is first.future
    first.future.result(timeout=60)
    simulator.AdvanceTo(3.5 * solution.time_step)  # t_3: finished, so it is used
    assert dut.memory(context).plan.start_knot >= 1


def _six_updates(dut, solution):
    """Six feedback steps 0.01 off the plan: (simulator, context, actuation, status)."""
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
    simulator, actuation = Simulator(dut, context), []
    for k in range(6):
        simulator.AdvanceTo((k + 0.5) * solution.time_step)
        actuation.append(dut.get_actuation_output_port().Eval(context).copy())
    return simulator, context, np.array(actuation), Status(dut.get_status_output_port().Eval(context))


def test_the_process_worker_prepares_what_the_inline_preparation_does_and_falls_back_to_a_thread(
        short_solved):
    """A forked process prepares the same plans, bit for bit, as deterministic mode (with a
    deadline it always meets); a memory that cannot travel to it moves the preparation to a
    thread with a warning, and the run goes on without a fallback; `close` ends the process."""
    problem, solution = short_solved
    outputs = []
    for kwargs in ({"mode": "realtime", "deadline": 60.0, "budget": 60.0, "worker": "process"}, {}):
        dut = UpdatedConstrainedFeedbackController(problem, solution=solution, **kwargs)
        simulator, context, actuation, status = _six_updates(dut, solution)
        outputs.append((actuation, status))
        if kwargs:
            assert dut.worker == "process"
            processes = dut.worker_processes
            dut.close()
            assert processes and all(process_has_ended(process) for process in processes)
    np.testing.assert_array_equal(outputs[0][0], outputs[1][0])
    assert np.any(outputs[0][0] != solution.u[:6])  # feedback on prepared plans, not the offline one
    assert outputs[0][1].deadline_misses == 0 and outputs[0][1].fallback == 0
    # a memory that does not pickle (a lambda in it) cannot reach the process
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=60.0,
                                               budget=60.0, worker="process")
    context = dut.CreateDefaultContext()
    memory = dut.memory(context)
    context.SetAbstractState(dut._memory_index, dataclasses.replace(
        memory, plan=dataclasses.replace(memory.plan, terminal_cost=lambda x: 0.0)))
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
    simulator = Simulator(dut, context)
    with pytest.warns(RuntimeWarning, match="preparing on a thread from now on"):
        simulator.AdvanceTo(1.5 * solution.time_step)
    simulator.AdvanceTo(4.5 * solution.time_step)
    assert dut.worker == "thread" and dut.memory(context).plan.start_knot >= 2
    assert Status(dut.get_status_output_port().Eval(context)).fallback == 0
    dut.close()
    with pytest.raises(ValueError, match="worker='gpu'"):
        UpdatedConstrainedFeedbackController(problem, solution=solution, worker="gpu")


class _StuckPreparation(Policy):
    """A law whose preparation never returns (as a child deadlocked after fork would)."""

    prepares = True
    stuck = True

    def initial_memory(self):
        return {"prepared": 0}

    def control(self, k, x, memory):
        return Decision(np.zeros(1), QPStatus.SOLVED, memory)

    def prepare(self, k, x, u, memory):
        if self.stuck:
            time.sleep(1e4)
        return {"prepared": memory["prepared"] + 1}


def test_a_killed_preparation_process_is_replaced_by_a_thread_and_the_run_goes_on():
    """The child killed between two preparations: the next request finds its pipe broken,
    the controller warns and prepares on a thread from then on, without a fallback."""
    policy = _StuckPreparation(num_states=2, u_min=[-1.0], u_max=[1.0], time_step=0.01, num_knots=20)
    policy.stuck = False
    dut = PolicyController(policy, mode="realtime", worker="process", deadline=5.0, budget=5.0)
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, np.zeros(2))
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.035)
    assert dut.memory(context)["prepared"] >= 2
    (process,) = dut.worker_processes
    os.kill(process.pid, signal.SIGKILL)
    assert process_has_ended(process, timeout=5.0)
    with pytest.warns(RuntimeWarning, match="preparing on a thread from now on"):
        simulator.AdvanceTo(0.075)
    simulator.AdvanceTo(0.125)
    assert dut.worker == "thread" and dut.memory(context)["prepared"] >= 8
    assert Status(dut.get_status_output_port().Eval(context)).fallback == 0
    dut.close()


def test_a_real_time_controller_prepares_on_threads_at_the_priority_it_reports():
    """The preparation threads run under SCHED_FIFO just above the thread that made the
    controller where the OS allows it (else the default policy, reported as None), as the
    kernel sees them; the preparations go on either way; a deterministic one has none."""
    policy = _StuckPreparation(num_states=2, u_min=[-1.0], u_max=[1.0], time_step=0.01, num_knots=20)
    policy.stuck = False
    dut = PolicyController(policy, mode="realtime", deadline=5.0, budget=5.0)
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, np.zeros(2))
    Simulator(dut, context).AdvanceTo(0.055)
    seen = {(os.sched_getscheduler(t.native_id), os.sched_getparam(t.native_id).sched_priority)
            for t in dut._executor.threads}
    priority = dut.preparation_priority
    dut.close()
    assert dut.memory(context)["prepared"] >= 4 and dut.preparation_priority is None  # closed: no threads
    if priority is None:
        assert seen == {(os.SCHED_OTHER, 0)}
    else:
        assert priority == above_caller() and seen == {(os.SCHED_FIFO, above_caller())}
    assert PolicyController(policy).preparation_priority is None


def _add_one_to_every_array(k, x, u, memory):
    return {key: value + 1.0 for key, value in memory.items()}


def test_the_process_preparer_round_trips_any_memory_through_or_beside_its_shared_memory():
    """Contiguous, strided and broadcast arrays come back equal (each a copy, none a view of
    the shared mapping), and so does a memory larger than the mapping (pickled whole)."""
    dut = ProcessPreparer(_add_one_to_every_array)
    mapping = np.frombuffer(dut.replies.mapping, dtype=np.uint8)
    try:
        rng = np.random.default_rng(0)
        small = {"plain": rng.standard_normal((7, 3)), "strided": rng.standard_normal((8, 6))[::2, 1:4],
                 "broadcast": np.broadcast_to(rng.standard_normal(3), (5, 3))}
        large = {"plain": rng.standard_normal(2_000_000)}  # 16 MB, twice the mapping
        for memory in (small, large, small):
            prepared, seconds = dut.submit(0, np.zeros(2), np.zeros(1), memory).result(timeout=30.0)
            assert prepared.keys() == memory.keys() and seconds >= 0.0
            for key, value in memory.items():
                np.testing.assert_array_equal(prepared[key], value + 1.0)
                assert not np.shares_memory(prepared[key], mapping)  # copied out, not a view of it
                assert prepared[key].flags.writeable
    finally:
        dut.shutdown()
    assert process_has_ended(dut.process, timeout=5.0)


def test_closing_one_process_worker_ends_its_child_at_once_while_another_lives():
    """Each child closes the copies a fork gave it of every parent end of a pipe, its own
    included: otherwise an idle child would never see its pipe close while a later child
    holds the parent's end too, and `close` would have to wait out the grace period (2 s)
    and terminate it."""
    policy = _StuckPreparation(num_states=2, u_min=[-1.0], u_max=[1.0], time_step=0.01, num_knots=10)
    policy.stuck = False
    first, second = (PolicyController(policy, mode="realtime", worker="process") for _ in range(2))
    processes = first.worker_processes
    start = time.perf_counter()
    first.close()
    assert time.perf_counter() - start < 1.5
    assert processes and all(process_has_ended(process) for process in processes)
    assert not any(process_has_ended(process) for process in second.worker_processes)
    second.close()


def test_close_ends_a_process_worker_stuck_in_a_preparation():
    """`close` does not wait for a preparation in flight: the stuck process is gone within a
    few seconds, its preparation is dropped, and the controller prepares inline afterwards."""
    policy = _StuckPreparation(num_states=2, u_min=[-1.0], u_max=[1.0], time_step=0.01, num_knots=10)
    dut = PolicyController(policy, mode="realtime", worker="process", deadline=0.005)
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, np.zeros(2))
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.035)
    assert Status(dut.get_status_output_port().Eval(context)).deadline_misses >= 1
    processes = dut.worker_processes
    start = time.perf_counter()
    dut.close()
    assert time.perf_counter() - start < 10.0
    assert processes and all(process_has_ended(process) for process in processes)
    assert dut.worker is None
    policy.stuck = False  # the parent's copy of the law; the child that was stuck is gone
    simulator.AdvanceTo(0.075)
    assert dut.memory(context)["prepared"] >= 3
    assert Status(dut.get_status_output_port().Eval(context)).fallback == 0


def test_cii_outrun_by_its_preparations_follows_the_offline_plan_and_catches_up(short_solved):
    """A capped window of 2 knots whose preparations stop (as after missed deadlines in
    real time): from the knot the plan no longer covers, the feedback is CI's on the
    offline plan, not the plan's last input held open loop; once preparations resume,
    the next plan starts at the next knot."""
    problem, solution = short_solved
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=2)
    ci = ConstrainedFeedbackController(solution)
    policy, prepare = dut.policy, dut.policy.prepare
    context, ci_context = dut.CreateDefaultContext(), ci.CreateDefaultContext()
    simulator, ci_simulator = Simulator(dut, context), Simulator(ci, ci_context)
    offsets = np.array([0.05, -0.3, 0.02, 0.1])
    for k in range(12):
        if k == 1:
            policy.prepare = lambda k, x, u, memory: memory  # every preparation late from t_1 on
        if k == 8:
            policy.prepare = prepare
        x = solution.x[k] + offsets
        dut.get_estimated_state_input_port().FixValue(context, x)
        ci.get_estimated_state_input_port().FixValue(ci_context, x)
        simulator.AdvanceTo((k + 0.5) * solution.time_step)
        ci_simulator.AdvanceTo((k + 0.5) * solution.time_step)
        plan = dut.memory(context).plan
        assert plan.start_knot == (1 if k < 8 else k + 1)
        if 3 <= k <= 8:  # the plan made at t_0 covers knots 1 and 2 only
            np.testing.assert_allclose(dut.get_actuation_output_port().Eval(context),
                                       ci.get_actuation_output_port().Eval(ci_context), rtol=0, atol=1e-12)
        assert Status(dut.get_status_output_port().Eval(context)).fallback == 0
    assert dut.memory(context).plan.start_knot == 12  # prepared again at t_8 .. t_11


def test_cii_capped_horizon(short_experiment, short_solved):
    problem, solution = short_solved
    capped = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=50)
    context = capped.CreateDefaultContext()
    x_measured = solution.x[0] + np.array([0.01, 0.0, 0.0, 0.0])
    capped.get_estimated_state_input_port().FixValue(context, x_measured)
    Simulator(capped, context).AdvanceTo(3.5 * solution.time_step)
    plan = capped.memory(context).plan
    assert (plan.start_knot, len(plan.u)) == (4, 50)
    cost_to_go = plan.terminal_cost
    np.testing.assert_array_equal(cost_to_go.x_bar, solution.x[54])
    np.testing.assert_array_equal(cost_to_go.r, solution.r[54])
    # A cap longer than the horizon changes nothing.
    long_cap = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10_000)
    uncapped = UpdatedConstrainedFeedbackController(problem, solution=solution)
    outputs = []
    for dut in (long_cap, uncapped):
        ctx = dut.CreateDefaultContext()
        dut.get_estimated_state_input_port().FixValue(ctx, x_measured)
        Simulator(dut, ctx).AdvanceTo(3.5 * solution.time_step)
        outputs.append(dut.memory(ctx).plan.u)
    np.testing.assert_array_equal(outputs[0], outputs[1])
    # Closed loop, unperturbed: the capped controller still holds the optimum.
    capped_run = short_experiment.replace(controllers=dataclasses.replace(
        short_experiment.run.controllers, cii_horizon_knots=50))
    diagram = capped_run.make_diagram(controller="cii", perturbed=False)
    assert diagram.GetSubsystemByName("controller").max_horizon_knots == 50
    log = capped_run.simulate("cii", perturbed=False)
    assert capped_run.case.cost(capped_run, log) == pytest.approx(solution.cost, rel=1e-3)
    with pytest.raises(ValueError, match="max_horizon_knots=0"):
        UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=0)


def test_a_copied_context_shares_the_memory_and_runs_on_alike(short_solved):
    """CII's and RTI's memories are immutable (the Policy contract): a Context copy shares
    them rather than deep-copying a plan twice a period, and the copy's run is the same."""
    problem, solution = short_solved
    for dut in (UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=20),
                RealTimeIterationController(problem, solution=solution, horizon_knots=10)):
        context = dut.CreateDefaultContext()
        dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
        Simulator(dut, context).AdvanceTo(2.5 * solution.time_step)
        copy = context.Clone()
        assert dut.memory(copy) is dut.memory(context)
        outputs = []
        for ctx in (context, copy):
            Simulator(dut, ctx).AdvanceTo(5.5 * solution.time_step)
            outputs.append(dut.get_actuation_output_port().Eval(ctx).copy())
        np.testing.assert_array_equal(outputs[0], outputs[1])


def test_a_capped_cii_refuses_a_solution_whose_cost_to_go_is_not_convex(short_solved):
    problem, solution = short_solved
    R = solution.R.copy()
    R[7] = -np.eye(R.shape[1])
    spoiled = dataclasses.replace(solution, R=R)
    with pytest.raises(ValueError, match="not positive semidefinite at knot 7"):
        UpdatedConstrainedFeedbackController(problem, solution=spoiled, max_horizon_knots=20)


def test_cii_jacobian_reuse_evaluates_the_map_every_kth_step_and_shifts_the_previous_plans(short_solved):
    """jacobian_reuse=3: of six preparations, the first and the fourth evaluate the map's
    Jacobians; the others use the previous plan's, shifted by one knot, bit for bit.
    jacobian_reuse=1 (CII) evaluates them at every step."""
    problem, solution = short_solved
    for reuse, fresh_steps in ((3, [0, 3]), (1, [0, 1, 2, 3, 4, 5])):
        policy = UpdatedConstrainedFeedbackController(problem, solution=solution,
                                                      jacobian_reuse=reuse).policy
        evaluated = []
        jacobians = problem.dynamics.jacobians
        memory = policy.initial_memory()
        try:
            for k in range(6):
                calls = []
                problem.dynamics.jacobians = lambda *args, _calls=calls, _real=jacobians, **kwargs: (
                    _calls.append(1), _real(*args, **kwargs))[1]
                previous = memory.plan
                memory = policy.prepare(k, solution.x[k] + 0.01, solution.u[k], memory)
                if calls:
                    evaluated.append(k)
                else:
                    np.testing.assert_array_equal(memory.plan.model.a, previous.model.a[1:])
                    np.testing.assert_array_equal(memory.plan.model.b, previous.model.b[1:])
        finally:
            problem.dynamics.jacobians = jacobians
        assert evaluated == fresh_steps, reuse
        assert memory.plan.start_knot == 6
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match=f"jacobian_reuse={bad!r}"):
            UpdatedConstrainedFeedbackController(problem, solution=solution, jacobian_reuse=bad)


def test_cii_and_rti_declare_their_preparation_apart_from_the_feedback(short_solved):
    problem, solution = short_solved
    controllers = all_controllers(problem, solution)
    for name in ("cii", "rti", "scheduled_cii", "scheduled_rti"):
        assert controllers[name].events == ("feedback", "preparation"), name
    for name in ("feedforward", "ci", "gated", "saturated", "riccati_cqp", "analytic"):
        assert controllers[name].events == ("feedback",), name
    # after the step at t_0 the plan for t_1 is there and the status reports both events' times
    dut = controllers["cii"]
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
    Simulator(dut, context).AdvanceTo(0.5 * solution.time_step)
    status = Status(dut.get_status_output_port().Eval(context))
    assert dut.memory(context).plan.start_knot == 1
    assert status.preparation_time > 0 and status.solve_time > 0


@pytest.mark.parametrize("name", ["ci", "cii", "rti", "scheduled_rti"])
def test_per_run_state_lives_in_the_context(short_solved, name):
    """One controller, two contexts: a run far off the plan in one leaves the other's outputs
    bit for bit those of a fresh controller (warm starts and plans are not on the object)."""
    problem, solution = short_solved
    shared, fresh = all_controllers(problem, solution)[name], all_controllers(problem, solution)[name]
    wild = shared.CreateDefaultContext()
    shared.get_estimated_state_input_port().FixValue(wild, solution.x[0] + np.array([3.0, -40.0, 0.5, 0.9]))
    Simulator(shared, wild).AdvanceTo(6.5 * solution.time_step)
    outputs = []
    for dut in (shared, fresh):
        context = dut.CreateDefaultContext()
        dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 0.01)
        Simulator(dut, context).AdvanceTo(6.5 * solution.time_step)
        outputs.append(dut.get_actuation_output_port().Eval(context).copy())
    np.testing.assert_array_equal(outputs[0], outputs[1])


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_an_experiments_realtime_run_closes_its_controller_and_its_worker_ends(vsa_scenario, worker):
    """`Experiment.simulate` in real time: afterwards the controller is closed and its worker
    threads (or forked process) have ended, though the controller itself is still referenced."""
    experiment = vsa_experiment_for(vsa_scenario, horizon=1.0, max_iterations=30)
    options = dataclasses.replace(experiment.run.controllers, cii_mode="realtime", cii_worker=worker)
    paced = experiment.replace(controllers=options)
    made, make = [], paced.make_controller

    def recorded(name):
        controller = make(name)
        made.append((controller, tuple(controller._executor.threads) if worker == "thread" else (),
                     controller.worker_processes))
        return controller

    paced.make_controller = recorded
    log = paced.simulate("cii", realtime=True)
    assert len(log.update_seconds) >= 90  # it ran, 100 periods of 10 ms
    (controller, threads, processes), = made
    assert controller.worker is None and (threads or processes)
    for thread in threads:
        thread.join(timeout=10.0)
        assert not thread.is_alive(), thread.name
    assert all(process_has_ended(process, timeout=10.0) for process in processes)


def test_the_realtime_worker_is_owned_shut_down_and_a_failed_preparation_dropped(short_solved):
    problem, solution = short_solved
    # a generous budget: on a loaded machine an inline preparation may take longer than one
    # period, and would then (rightly) be discarded
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, mode="realtime", deadline=60.0,
                                               budget=60.0, worker="thread")
    assert dut.worker == "thread"
    calls = []
    prepare = dut.policy.prepare

    def fails_once(*args):
        calls.append(1)
        if len(calls) == 1:
            raise OverflowError("a state of 1e200")
        return prepare(*args)

    dut.policy.prepare = fails_once
    context = dut.CreateDefaultContext()
    dut.get_estimated_state_input_port().FixValue(context, solution.x[0])
    simulator = Simulator(dut, context)
    for k in range(1, 6):
        simulator.AdvanceTo((k + 0.5) * solution.time_step)
        assert Status(dut.get_status_output_port().Eval(context)).fallback == 0, k
    assert len(calls) >= 4 and dut.memory(context).plan.start_knot >= 4  # preparing again after the failure
    threads = dut._executor.threads
    dut.close()
    for thread in threads:  # each ends after the preparation it runs
        thread.join(timeout=10.0)
        assert not thread.is_alive(), thread.name
    simulator.AdvanceTo(8.5 * solution.time_step)  # closed: preparations run inline
    assert dut.memory(context).plan.start_knot == 9

