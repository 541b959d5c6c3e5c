"""CII's preparation as a job for a real-time worker thread (`Policy.preparation`): the same
plan as `prepare`, a result the feedback takes when the compiled code signals it, and the
Python path where the compiled one declines.

The reference is `UpdatedConstrainedFeedbackPolicy.prepare` itself (and, for the declined
job, its step-by-step Python path), on the UR10's first sub-task at 10 ms.
"""

import os
import signal
import threading
import time

import numpy as np
import pytest
from numba import njit
from pydrake.systems.analysis import Simulator

from cofc_drake.controllers import Preparation, SchedulePolicy, Status, UpdatedConstrainedFeedbackController
from cofc_drake.controllers import base as controller_base
from cofc_drake.controllers.base import process_has_ended
from cofc_drake.controllers.process_worker import ProcessPreparer, _CompiledChannel
from cofc_drake.controllers.thread_worker import (
    CompiledPreparer,
    DeclinedJobError,
    Mailbox,
    _CompiledFuture,
    above_caller,
    default_threads,
    serve_compiled,
)
from cofc_drake.controllers.updated import UpdatedConstrainedFeedbackPolicy
from cofc_drake.diagrams.ur10_experiment import Ur10Scenario, subtask_problem
from cofc_drake.kernels.signals import (
    FUTEX_AVAILABLE,
    compare_and_swap,
    new_signal,
    raise_signal,
    signal_seconds,
    signalled,
)
from cofc_drake.solvers.solver import CompiledIteration, SuccessiveApproximationSolver

PLAN_FIELDS = ("u", "x", "hessian", "feedback_gain", "gradient", "R", "r")


@pytest.fixture(scope="module")
def ur10():
    problem = subtask_problem("AB", Ur10Scenario(time_step=0.01, plan_within_limits=False))
    return problem, SuccessiveApproximationSolver(problem).solve()


def _off_plan(memory, k):
    local = k - memory.plan.start_knot
    return memory.plan.x[local] + 1e-2 * np.sin(k + np.arange(12)), memory.plan.u[local]


def _assert_same_memory(ours, theirs):
    for name in PLAN_FIELDS:
        np.testing.assert_array_equal(getattr(ours.plan, name), getattr(theirs.plan, name), err_msg=name)
    np.testing.assert_array_equal(ours.plan.model.a, theirs.plan.model.a)
    assert ours.plan.cost == theirs.plan.cost and ours.plan.start_knot == theirs.plan.start_knot
    assert ours.regularization == theirs.regularization


def test_a_signal_is_raised_after_what_was_written_and_times_the_call():
    signal = new_signal()
    assert not signalled(signal)
    raise_signal(signal, 5)
    assert signalled(signal) and signal[1] == 5 and signal[2] > 5
    assert signal_seconds(signal) == pytest.approx((signal[2] - 5) * 1e-9)


@pytest.mark.parametrize("cap", [10, None])
def test_cii_preparation_job_gives_the_plan_of_prepare_bit_for_bit(ur10, cap):
    """Over steps off the plan: the job is not done before it runs, is done after, and its
    memory is exactly `prepare`'s (the same compiled call); its time is the call's."""
    problem, solution = ur10
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=cap)
    memory = policy.initial_memory()
    for k in range(5):
        x, u = _off_plan(memory, k)
        job = policy.preparation(k, x, u, memory)
        assert isinstance(job, Preparation) and not job.done()
        job.run()
        assert job.done() and 0.0 < job.seconds < 60.0
        prepared = job.memory()
        _assert_same_memory(prepared, policy.prepare(k, x, u, memory))
        memory = prepared
    last = problem.num_knots - 1
    assert policy.preparation(last, *_off_plan(memory, memory.plan.start_knot), memory) is None


def test_cii_has_no_job_where_its_preparation_is_not_one_compiled_call(ur10):
    problem, solution = ur10
    x, u = solution.x[0] + 1e-3, solution.u[0]
    two = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, iterations=2)
    assert two.preparation(0, x, u, two.initial_memory()) is None
    reuse = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, jacobian_reuse=2)
    memory = reuse.initial_memory()
    assert reuse.preparation(0, x, u, memory) is not None  # the offline plan has no model: evaluated
    memory = reuse.prepare(0, x, u, memory)
    assert reuse.preparation(1, *_off_plan(memory, 1), memory) is None  # its Jacobians are reused


def test_a_declined_compiled_iteration_runs_the_python_path_on_the_worker(ur10, monkeypatch):
    problem, solution = ur10
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=10)
    memory = policy.initial_memory()
    x, u = _off_plan(memory, 0)
    monkeypatch.setattr(CompiledIteration, "run", lambda self: -1)  # as for a cQP not positive definite
    job = policy.preparation(0, x, u, memory)
    job.run()
    assert job.done() and job.seconds > 0.0
    policy._solver._iteration_costs = False  # the step-by-step Python path
    _assert_same_memory(job.memory(), policy.prepare(0, x, u, memory))


def test_a_schedule_tags_its_segments_job(ur10):
    problem, solution = ur10
    schedule = SchedulePolicy([(problem, solution), (problem, solution)], make_policy=lambda p, s: (
        UpdatedConstrainedFeedbackPolicy(p, solution=s, max_horizon_knots=10)))
    memory = schedule.initial_memory()
    x, u = solution.x[0] + 1e-3, solution.u[0]
    job = schedule.preparation(0, x, u, memory)
    job.run()
    index, inner = job.memory()
    expected_index, expected = schedule.prepare(0, x, u, memory)
    assert index == expected_index == 0
    _assert_same_memory(inner, expected)
    assert schedule.preparation(problem.num_knots - 1, x, u, memory) is None  # the next segment's first knot


def test_realtime_cii_takes_a_signalled_plan_while_its_worker_is_held(ur10, monkeypatch):
    """The worker threads of the interpreter (where no compiled worker can run) are held
    after the compiled call (as by a simulation that keeps the interpreter): the feedback
    still takes each plan, misses no deadline, and plays what deterministic mode plays."""
    problem, solution = ur10
    monkeypatch.setattr(controller_base, "FUTEX_AVAILABLE", False)
    gate, compiled_run = threading.Event(), CompiledIteration.run

    def held(self):
        status = compiled_run(self)
        gate.wait(60.0)
        return status

    def run(controller, steps):
        context = controller.CreateDefaultContext()
        controller.get_estimated_state_input_port().FixValue(context, solution.x[0] + 1e-3)
        Simulator(controller, context).AdvanceTo((steps + 0.5) * solution.time_step)
        return context

    monkeypatch.setattr(CompiledIteration, "run", held)
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10,
                                               mode="realtime", deadline=0.5, budget=60.0)
    try:
        context = run(dut, 2)  # two preparations, one per worker thread, both held
        status = Status(dut.get_status_output_port().Eval(context))
        assert status.deadline_misses == 0 and status.fallback == 0.0
        assert dut.memory(context).plan.start_knot == 2
        actuation = dut.get_actuation_output_port().Eval(context).copy()
    finally:
        gate.set()
        dut.close()
    deterministic = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10)
    reference = run(deterministic, 2)
    np.testing.assert_array_equal(actuation, deterministic.get_actuation_output_port().Eval(reference))


def test_a_plan_that_cannot_be_built_from_a_finished_job_is_dropped(ur10, monkeypatch):
    """Building the plan on the feedback's thread raises (as an invalid result would): the
    feedback keeps the previous plan and goes on, as for a failed preparation."""
    problem, solution = ur10

    def broken(self):
        raise ValueError("a plan that cannot be built")

    monkeypatch.setattr(CompiledIteration, "result", broken)
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10,
                                               mode="realtime", deadline=60.0, budget=60.0)
    try:
        context = dut.CreateDefaultContext()
        dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 1e-3)
        Simulator(dut, context).AdvanceTo(3.5 * solution.time_step)
        status = Status(dut.get_status_output_port().Eval(context))
        assert status.deadline_misses == 0 and status.fallback == 0.0
        assert dut.memory(context).plan.start_knot == 0  # still the offline plan
        u = dut.get_actuation_output_port().Eval(context)
        assert np.all(np.isfinite(u)) and np.all(u >= problem.u_min) and np.all(u <= problem.u_max)
    finally:
        dut.close()


def _deterministic_actuation(problem, solution, steps=6):
    """The actuation after `steps` steps of deterministic CII (10-knot window), the reference."""
    deterministic = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10)
    return deterministic.get_actuation_output_port().Eval(_six_steps(deterministic, solution, steps)).copy()


def _realtime_run(problem, solution, *, compiled: bool, worker: str = "thread"):
    """A real-time CII (10-knot window, deadlines it always meets) run six steps, checked for no
    miss and no fallback: (controller, its context), the controller not closed. `compiled`
    lets it use the compiled worker also where SCHED_FIFO is refused."""
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10,
                                               mode="realtime", deadline=60.0, budget=60.0, worker=worker)
    if compiled:
        dut._compiled_allowed = FUTEX_AVAILABLE
    context = _six_steps(dut, solution)
    status = Status(dut.get_status_output_port().Eval(context))
    assert status.deadline_misses == 0 and status.fallback == 0.0
    assert dut.memory(context).plan.start_knot == 6
    return dut, context


def _six_steps(controller, solution, steps=6):
    context = controller.CreateDefaultContext()
    controller.get_estimated_state_input_port().FixValue(context, solution.x[0] + 1e-3)
    Simulator(controller, context).AdvanceTo((steps + 0.5) * solution.time_step)
    return context


def test_the_compiled_worker_prepares_the_plan_of_prepare_bit_for_bit_and_ends(ur10):
    """Jobs posted to a `CompiledPreparer` one after another (the thread waits inside
    compiled code between them): each memory is exactly `prepare`'s, its signal is raised;
    a job that declines (a state that is not finite) says so and writes nothing; shutdown
    ends the thread."""
    problem, solution = ur10
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=10)
    memory = policy.initial_memory()
    worker = CompiledPreparer(problem.dynamics.loops)
    try:
        for k in range(4):
            x, u = _off_plan(memory, k)
            job = policy.preparation(k, x, u, memory)
            future = worker.submit(job.compiled())
            ran, seconds = future.result(timeout=120.0)
            assert ran is job.compiled() and future.done() and job.done() and 0.0 < seconds < 60.0
            prepared = job.memory()
            _assert_same_memory(prepared, policy.prepare(k, x, u, memory))
            memory = prepared
        x, u = _off_plan(memory, 4)
        bad = policy.preparation(4, np.full_like(x, np.nan), u, memory)
        with pytest.raises(DeclinedJobError):
            worker.submit(bad.compiled()).result(timeout=60.0)
        assert not bad.done()
    finally:
        worker.shutdown(wait=True)
    assert not worker.threads[0].is_alive()
    with pytest.raises(RuntimeError, match="shut down"):
        worker.submit(job.compiled())


def test_without_a_real_time_priority_cii_prepares_on_the_interpreters_threads(ur10, monkeypatch):
    """Where SCHED_FIFO is refused (as without the permission) no compiled worker starts: its
    one thread would have no second to take over. The run plays what deterministic mode plays."""
    problem, solution = ur10
    monkeypatch.setattr(controller_base, "above_caller", lambda: None)
    dut, context = _realtime_run(problem, solution, compiled=False)
    try:
        assert dut.preparation_priority is None and dut._compiled_workers == {}
        actuation = dut.get_actuation_output_port().Eval(context).copy()
    finally:
        dut.close()
    np.testing.assert_array_equal(actuation, _deterministic_actuation(problem, solution))


def test_realtime_cii_prepares_on_the_compiled_worker_and_plays_what_deterministic_mode_plays(ur10):
    problem, solution = ur10
    dut, context = _realtime_run(problem, solution, compiled=True)
    try:
        actuation = dut.get_actuation_output_port().Eval(context).copy()
        (worker, _), = dut._compiled_workers.values()
        # the six plans the feedbacks took ran there (the seventh, posted at t_6, may be done too)
        assert worker.threads[0].is_alive() and int(worker.finished[0]) >= 6
    finally:
        dut.close()
    worker.threads[0].join(timeout=10.0)
    assert not worker.threads[0].is_alive()  # `close` ended it
    np.testing.assert_array_equal(actuation, _deterministic_actuation(problem, solution))


def test_a_job_the_compiled_worker_declines_is_prepared_on_a_thread_of_the_interpreter(ur10, monkeypatch):
    """Every compiled job reported declined: the feedback hands each to the interpreter's
    threads, whose Python path prepares it, and the run plays what deterministic mode plays."""
    problem, solution = ur10
    monkeypatch.setattr(_CompiledFuture, "result", lambda self, timeout=None: (_ for _ in ()).throw(
        DeclinedJobError()))
    dut, context = _realtime_run(problem, solution, compiled=True)
    try:
        assert dut._compiled_workers  # it was offered each job first
        actuation = dut.get_actuation_output_port().Eval(context).copy()
    finally:
        dut.close()
    np.testing.assert_array_equal(actuation, _deterministic_actuation(problem, solution))


def test_a_mailbox_lays_its_fields_out_apart_within_its_size():
    """Each field written in turn leaves the others and the bytes past `Mailbox.NBYTES` alone."""
    buffer = bytearray(Mailbox.NBYTES + 64)
    mailbox = Mailbox(buffer)
    names = [name for name, _, _ in Mailbox.FIELDS]
    for i, name in enumerate(names):
        getattr(mailbox, name)[:] = i + 1
    for i, name in enumerate(names):
        assert np.all(getattr(mailbox, name) == i + 1), name
    assert buffer[Mailbox.NBYTES:] == bytes(64)


@pytest.mark.skipif(not FUTEX_AVAILABLE, reason="compiled jobs reach a process through futexes (Linux)")
def test_a_worker_process_runs_compiled_jobs_in_shared_memory_bit_for_bit(ur10):
    """Jobs posted one after another to a worker process's compiled thread: each memory is
    exactly `prepare`'s and owns its arrays (none a view of the shared mapping), nothing is
    pickled; a job that declines says so and writes nothing; loops the child has no thread
    for, and a job too large for the mapping, are not taken; shutdown ends the child."""
    problem, solution = ur10
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=10)
    memory = policy.initial_memory()
    assert policy.preparation_loops() == (problem.dynamics.loops,)
    worker = ProcessPreparer(policy.prepare, loops=policy.preparation_loops())
    (channel,) = worker._channels
    mapping = np.frombuffer(channel.mapping, dtype=np.uint8)
    try:
        for k in range(4):
            x, u = _off_plan(memory, k)
            job = policy.preparation(k, x, u, memory)
            future = worker.submit_compiled(job.compiled())
            assert not job.done()  # its arrays are the parent's: filled in by `result`
            ran, seconds = future.result(timeout=120.0)
            assert ran is job.compiled() and job.done() and 0.0 < seconds < 60.0
            prepared = job.memory()
            _assert_same_memory(prepared, policy.prepare(k, x, u, memory))
            assert not any(np.shares_memory(getattr(prepared.plan, name), mapping) for name in PLAN_FIELDS)
            memory = prepared
        assert worker.compiled_jobs == 4 and worker.pickled_jobs == 0
        bad = policy.preparation(4, np.full_like(x, np.nan), u, memory)
        with pytest.raises(DeclinedJobError):
            worker.submit_compiled(bad.compiled()).result(timeout=60.0)
        assert not bad.done()
        small = _CompiledChannel(problem.dynamics.loops, 4096)
        fitting = policy.preparation(4, *_off_plan(memory, 4), memory).compiled()
        assert small.submit(fitting, lambda: True) is None
    finally:
        worker.shutdown()
    assert process_has_ended(worker.process, timeout=5.0)
    with pytest.raises(RuntimeError, match="shut down"):
        worker.submit_compiled(job.compiled())
    other = ProcessPreparer(policy.prepare)
    try:
        assert other.loops == () and other.submit_compiled(job.compiled()) is None
    finally:
        other.shutdown()


@pytest.mark.skipif(not FUTEX_AVAILABLE, reason="compiled jobs reach a process through futexes (Linux)")
def test_realtime_cii_on_a_worker_process_plays_what_deterministic_mode_plays_without_pickling(ur10):
    """Every preparation goes to the child's compiled thread, at the priority the controller
    reports (as the kernel sees the child's threads), and the run is deterministic mode's."""
    problem, solution = ur10
    dut, context = _realtime_run(problem, solution, compiled=False, worker="process")
    try:
        actuation = dut.get_actuation_output_port().Eval(context).copy()
        executor, (process,) = dut._executor, dut.worker_processes
        policies = [os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{process.pid}/task")]
        priority = dut.preparation_priority
    finally:
        dut.close()
    assert executor.compiled_jobs >= 6 and executor.pickled_jobs == 0
    if priority is None:
        assert os.SCHED_FIFO not in policies
    else:
        assert priority == above_caller() and policies.count(os.SCHED_FIFO) == default_threads()
    np.testing.assert_array_equal(actuation, _deterministic_actuation(problem, solution))


@pytest.mark.skipif(not FUTEX_AVAILABLE, reason="compiled jobs reach a process through futexes (Linux)")
def test_a_job_a_worker_process_declines_is_prepared_there_from_the_pickled_request(ur10, monkeypatch):
    """Every compiled job reported declined: the feedback sends the request pickled to the
    same child, whose `prepare` decides, and the run plays what deterministic mode plays."""
    problem, solution = ur10
    monkeypatch.setattr(_CompiledFuture, "result", lambda self, timeout=None: (_ for _ in ()).throw(
        DeclinedJobError()))
    dut, context = _realtime_run(problem, solution, compiled=False, worker="process")
    try:
        actuation = dut.get_actuation_output_port().Eval(context).copy()
        executor = dut._executor
    finally:
        dut.close()
    assert executor.compiled_jobs >= 6 and executor.pickled_jobs >= 6
    np.testing.assert_array_equal(actuation, _deterministic_actuation(problem, solution))


@pytest.mark.skipif(not FUTEX_AVAILABLE, reason="compiled jobs reach a process through futexes (Linux)")
def test_a_worker_process_killed_under_a_compiled_job_is_replaced_by_a_thread(ur10):
    """The child killed while the feedback waits for its compiled job: once the deadline
    passes the controller finds it gone, warns, prepares on threads from then on and goes on
    without a fallback."""
    problem, solution = ur10
    dut = UpdatedConstrainedFeedbackController(problem, solution=solution, max_horizon_knots=10,
                                               mode="realtime", deadline=0.2, budget=60.0, worker="process")
    try:
        context = dut.CreateDefaultContext()
        dut.get_estimated_state_input_port().FixValue(context, solution.x[0] + 1e-3)
        simulator = Simulator(dut, context)
        simulator.AdvanceTo(2.5 * solution.time_step)
        (process,) = dut.worker_processes
        os.kill(process.pid, signal.SIGKILL)
        assert process_has_ended(process, timeout=5.0)
        with pytest.warns(RuntimeWarning, match="preparing on a thread from now on"):
            simulator.AdvanceTo(4.5 * solution.time_step)
        simulator.AdvanceTo(8.5 * solution.time_step)
        status = Status(dut.get_status_output_port().Eval(context))
        assert dut.worker == "thread" and status.fallback == 0.0
        assert dut.memory(context).plan.start_knot >= 6
    finally:
        dut.close()


@njit(nogil=True)
def _claim_in_turn(word, last, mine):
    """Claims each of 1..last that it can (moving word[0] from v - 1 to v), marking its own in
    `mine`, waiting while the other thread holds the value before."""
    for value in range(1, last + 1):
        while word[0] < value - 1:
            pass
        if compare_and_swap(word, value - 1, value):
            mine[value] = 1


@njit
def _swap(word, expected, value):
    return compare_and_swap(word, expected, value)


def test_of_two_threads_racing_compare_and_swap_exactly_one_claims_each_value():
    word, last = np.zeros(1, dtype=np.int32), 200_000
    marks = [np.zeros(last + 1, dtype=np.int8) for _ in range(2)]
    _claim_in_turn(np.zeros(1, dtype=np.int32), 1, marks[0].copy())  # compiled before the race
    threads = [threading.Thread(target=_claim_in_turn, args=(word, last, mine)) for mine in marks]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert word[0] == last
    np.testing.assert_array_equal(marks[0][1:] + marks[1][1:], 1)  # one claim per value, none twice
    assert not _swap(word, last - 1, 7) and word[0] == last
    assert _swap(word, last, -1) and word[0] == -1


@pytest.mark.skipif(not FUTEX_AVAILABLE, reason="compiled workers wait on futexes (Linux)")
def test_two_compiled_threads_run_each_job_once_and_a_lone_backup_takes_it_after_its_delay(ur10):
    """Two threads on one mailbox with no delay between them race for every job: each job is
    claimed once and prepares `prepare`'s plan. A thread with a delay and no first thread
    to leave it to takes the job itself, no sooner than the delay."""
    problem, solution = ur10
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=10)
    memory = policy.initial_memory()
    worker = CompiledPreparer(problem.dynamics.loops, threads=2)
    try:
        for k in range(8):
            x, u = _off_plan(memory, k)
            job = policy.preparation(k, x, u, memory)
            worker.submit(job.compiled()).result(timeout=120.0)
            prepared = job.memory()
            _assert_same_memory(prepared, policy.prepare(k, x, u, memory))
            memory = prepared
        assert int(worker._mailbox.claimed[0]) == int(worker.finished[0]) == 8
    finally:
        worker.shutdown(wait=True)
    mailbox, delay = Mailbox(), 0.05
    backup = threading.Thread(target=serve_compiled, args=(problem.dynamics.loops, mailbox, None, delay))
    backup.start()
    try:
        first = policy.initial_memory()
        job = policy.preparation(0, *_off_plan(first, 0), first).compiled()
        arrays, values, sizes = job.served()
        posted = time.perf_counter()
        mailbox.post_job([array.ctypes.data for array in arrays], values, sizes)
        future = _CompiledFuture(mailbox, 1, job)
        future.result(timeout=60.0)
        assert time.perf_counter() - posted >= delay and job.done()
    finally:
        mailbox.close()
        backup.join(timeout=10.0)
    assert not backup.is_alive()
