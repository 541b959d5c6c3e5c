"""The preparation threads: each request runs once, on the first free thread, on cores of its own."""

import os
import threading
import time

import numpy as np
import pytest

from cofc_drake.controllers.process_worker import ProcessPreparer
from cofc_drake.controllers.thread_worker import (
    CompiledPreparer,
    ThreadPreparer,
    above_caller,
    default_threads,
)


def _echo(k, x, u, memory):
    return (k, float(np.sum(x)), float(np.sum(u)), memory)


def test_each_request_runs_once_and_returns_its_result_and_time():
    calls = []
    lock = threading.Lock()

    def prepare(k, x, u, memory):
        with lock:
            calls.append(k)
        return _echo(k, x, u, memory)

    preparer = ThreadPreparer(prepare, threads=2)
    try:
        for k in range(200):
            result, seconds = preparer.submit(k, np.full(3, k), np.ones(2), "m").result(timeout=10.0)
            assert result == (k, 3.0 * k, 2.0, "m")
            assert 0.0 <= seconds < 10.0
    finally:
        preparer.shutdown(wait=True)
    assert calls == list(range(200))  # once each, none run twice by the two threads


def test_a_request_goes_to_the_free_thread_while_another_is_held():
    held, release = threading.Event(), threading.Event()

    def prepare(k, x, u, memory):
        if k == 0:
            held.set()
            release.wait(timeout=30.0)
        return k

    preparer = ThreadPreparer(prepare, threads=2)
    try:
        first = preparer.submit(0, None, None, None)
        assert held.wait(timeout=10.0)
        # one thread is held inside the first request: the other takes the second at once
        assert preparer.submit(1, None, None, None).result(timeout=10.0)[0] == 1
        assert not first.done()
    finally:
        release.set()
        preparer.shutdown(wait=True)
    assert first.result(timeout=1.0)[0] == 0


def test_with_a_backup_delay_the_first_thread_prepares_and_the_second_only_when_it_is_held():
    held, release = threading.Event(), threading.Event()
    runs = []

    def prepare(k, x, u, memory):
        runs.append((k, threading.current_thread().name, time.perf_counter()))
        if k == "hold":
            held.set()
            release.wait(timeout=30.0)
        return k

    preparer = ThreadPreparer(prepare, threads=2, backup_delay=0.2, name="dut")
    try:
        for k in range(20):
            preparer.submit(k, None, None, None).result(timeout=10.0)
        assert {name for _, name, _ in runs} == {"dut-0"}  # free, the first thread takes each one
        first = preparer.submit("hold", None, None, None)
        assert held.wait(timeout=10.0)
        submitted = time.perf_counter()
        assert preparer.submit("late", None, None, None).result(timeout=10.0)[0] == "late"
        k, name, started = runs[-1]
        assert (k, name) == ("late", "dut-1") and started - submitted >= 0.2  # after the delay only
    finally:
        release.set()
        preparer.shutdown(wait=True)
    assert first.result(timeout=1.0)[0] == "hold"


def test_the_threads_wait_on_cores_of_their_own():
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("one core: the two threads cannot be kept apart")  # not a missing feature
    preparer = ThreadPreparer(_echo, threads=2)
    try:
        preparer.submit(0, np.zeros(1), np.zeros(1), None).result(timeout=10.0)
        sets = [os.sched_getaffinity(thread.native_id) for thread in preparer.threads]
    finally:
        preparer.shutdown(wait=True)
    assert not sets[0] & sets[1]
    assert sets[0] | sets[1] == set(cores)
    assert default_threads() == 2


def test_an_error_reaches_the_future_and_shutdown_cancels_what_no_thread_started():
    release = threading.Event()
    started = threading.Semaphore(0)

    def prepare(k, x, u, memory):
        if k == "bad":
            raise OverflowError("a state of 1e200")
        started.release()
        release.wait(timeout=30.0)
        return k

    preparer = ThreadPreparer(prepare, threads=2)
    with pytest.raises(OverflowError, match="1e200"):
        preparer.submit("bad", None, None, None).result(timeout=10.0)
    running = [preparer.submit(k, None, None, None) for k in (1, 2)]
    for _ in running:
        assert started.acquire(timeout=10.0)  # both threads held
    waiting = preparer.submit(3, None, None, None)
    preparer.shutdown(wait=False)
    assert waiting.cancelled()
    with pytest.raises(RuntimeError, match="shut down"):
        preparer.submit(4, None, None, None)
    release.set()
    for thread in preparer.threads:
        thread.join(timeout=10.0)
        assert not thread.is_alive()
    assert sorted(f.result(timeout=1.0)[0] for f in running) == [1, 2]


_PREPARERS = {"threads": lambda **kw: ThreadPreparer(_echo, **kw),
              "compiled": lambda **kw: CompiledPreparer(None, **kw),
              "process": lambda **kw: ProcessPreparer(_echo, **kw)}
"""Each preparer, made with keyword arguments only; all check them before starting anything."""


@pytest.mark.parametrize("kind", ["threads", "compiled"])
@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_a_bad_thread_count_is_named(kind, threads):
    with pytest.raises(ValueError, match=f"threads={threads!r}"):
        _PREPARERS[kind](threads=threads)


@pytest.mark.parametrize("kind", sorted(_PREPARERS))
@pytest.mark.parametrize("delay", [-0.1, float("nan"), float("inf"), "0.1", False])
def test_a_bad_backup_delay_is_named(kind, delay):
    with pytest.raises(ValueError, match="backup_delay="):
        _PREPARERS[kind](backup_delay=delay)


@pytest.mark.parametrize("kind", sorted(_PREPARERS))
@pytest.mark.parametrize("priority", [0, 100, 1.5, True, "1"])
def test_a_bad_priority_is_named(kind, priority):
    with pytest.raises(ValueError, match=f"priority={priority!r}"):
        _PREPARERS[kind](priority=priority)


def _policy_of(thread_id: int) -> tuple[int, int]:
    return os.sched_getscheduler(thread_id), os.sched_getparam(thread_id).sched_priority


def _policies_after_a_request(preparer: ThreadPreparer) -> set[tuple[int, int]]:
    """Runs one request on `preparer` (it must come back), shuts it down and returns the
    (policy, priority) the kernel reports for its threads."""
    try:
        assert preparer.submit(7, np.ones(2), np.ones(1), None).result(timeout=10.0)[0][0] == 7
        return {_policy_of(thread.native_id) for thread in preparer.threads}
    finally:
        preparer.shutdown(wait=True)


def test_the_threads_run_at_the_priority_they_report_and_still_prepare():
    lowest = os.sched_get_priority_min(os.SCHED_FIFO)
    for asked in (None, lowest + 2):
        preparer = ThreadPreparer(_echo, threads=2, priority=asked)
        seen = _policies_after_a_request(preparer)
        # what the kernel says of each thread: all real-time at the priority reported, or none
        if preparer.priority is None:
            assert seen == {_policy_of(0)}  # this thread's, as inherited
        else:
            assert asked is not None and seen == {(os.SCHED_FIFO, asked)} and preparer.priority == asked


def test_above_caller_is_the_lowest_real_time_priority_or_one_above_a_real_time_caller():
    lowest = os.sched_get_priority_min(os.SCHED_FIFO)
    answers = {}

    def ask(policy):
        if policy is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(policy))  # this thread only
            except OSError:
                answers[policy] = "refused"
                return
        answers[policy] = (above_caller(), _policy_of(0))

    for policy in (None, lowest + 4):
        thread = threading.Thread(target=ask, args=(policy,))
        thread.start()
        thread.join(timeout=10.0)
    assert answers[None] == (lowest, (os.SCHED_OTHER, 0))
    if answers[lowest + 4] != "refused":  # without the permission there is no real-time caller
        assert answers[lowest + 4] == (lowest + 5, (os.SCHED_FIFO, lowest + 4))
    assert _policy_of(0) == (os.SCHED_OTHER, 0)  # the test's own thread was left alone


def test_a_refused_priority_leaves_every_thread_on_the_default_policy(monkeypatch):
    """The OS refusing the second thread (as without the permission) after granting the
    first: the first is put back on the policy it inherited (this thread's), `priority`
    says None and the requests still run."""
    real = os.sched_setscheduler
    granted = []

    def refuse_after_the_first(thread_id, policy, param):
        if policy == os.SCHED_FIFO and granted:
            raise PermissionError(1, "Operation not permitted")
        if policy == os.SCHED_FIFO:
            granted.append(thread_id)
        return real(thread_id, policy, param)

    monkeypatch.setattr(os, "sched_setscheduler", refuse_after_the_first)
    lowest = os.sched_get_priority_min(os.SCHED_FIFO)
    preparer = ThreadPreparer(_echo, threads=2, priority=lowest)
    assert _policies_after_a_request(preparer) == {_policy_of(0)} and preparer.priority is None
