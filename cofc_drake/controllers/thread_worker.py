"""Threads of this process that prepare a policy's memory, each request offered to all of them.

`ThreadPreparer` is the ``worker="thread"`` of `PolicyController`. A request wakes every
one of its threads; the first to claim it runs it and the others go back to waiting
(with a ``backup_delay``, the threads after the first leave it to the first for that
long). The threads are kept on different cores (the process's cores dealt out in turn),
so a core that is busy with other work when the request comes costs at most the delay:
the thread on another core takes it. On the project's shared 2-core VM a kernel thread
(``kdamond``, the kernel's memory-access monitor) holds one core or the other for 1-4 ms
every half second, which a single preparation thread on that core waits out; two
threads, one per core, removed those misses (benchmarks/bench_cii.py, UR10 at 10 knots:
5-13 misses per run with one thread, 0-2 with two). One thread per core, two at most: a
third would only wake once more per request.

With a `priority`, the threads run under the real-time policy SCHED_FIFO where the operating
system allows it (Linux, with the permission: root, CAP_SYS_NICE or an ``rtprio`` limit), so
that no thread of the default policy takes their core in the middle of a preparation: on the
project's VM ``kdamond`` did, for 1.1-1.7 ms at a time, about once a second (the UR10's
CII at 1 ms, eight alternated runs each: 0-10 misses per run at 50 knots with the default
policy, 0-1 under SCHED_FIFO; 4-169 against 0-51 at 75 knots; docs/comparisons.md).
`above_caller` is the priority a real-time controller asks for: the lowest real-time one,
or one above the thread that makes the threads where that runs under a real-time policy
itself (a backup thread can then take its core).

`CompiledPreparer` runs CII's compiled preparation (`Policy.preparation` with a compiled
job) on one more thread, which waits for its jobs inside compiled code
(`cofc_drake.kernels.loops.serve_iterations`, asleep on a futex): a job posted to it starts
without the interpreter, which a `ThreadPreparer`'s threads need first and which another
thread may hold for milliseconds (instrumented UR10 runs: both of those threads starting
0.6-3.5 ms late together, neither on a run queue). A job it declines, or whose compiled
call raises, goes to the `ThreadPreparer`, whose Python path decides. A real-time controller
uses it only where its thread gets SCHED_FIFO: on the default policy its one thread, without
a second to take over, missed more than the `ThreadPreparer`'s two (docs/comparisons.md).

The preparation holds the interpreter except inside compiled code that releases it.
CII's compiled iteration runs as such code from start to end and signals its result
from there (`cofc_drake.controllers.base.Preparation`): the feedback does not wait for
the thread to get the interpreter back, which the simulation may keep for a while.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import os
import queue
import threading
import time
import typing

import numpy as np

from cofc_drake.kernels.signals import post, wait_while_for


class _Job:
    """One request: the future its result goes to, its arguments, and the lock whose first
    holder runs it."""

    __slots__ = ("future", "args", "claim", "claimed")

    def __init__(self, future: concurrent.futures.Future, args: tuple):
        self.future = future
        self.args = args
        self.claim = threading.Lock()
        self.claimed = threading.Event()


def _allowed_cores() -> list[int] | None:
    """The cores this process may run on (None where the platform does not say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None


def default_threads() -> int:
    """Threads of a `ThreadPreparer` by default: one per core this process may run on, two
    at most."""
    cores = _allowed_cores()
    count = len(cores) if cores is not None else (os.cpu_count() or 1)
    return max(1, min(2, count))


def above_caller() -> int | None:
    """The SCHED_FIFO priority just above the calling thread's: one more than its own under
    a real-time policy (at most the policy's highest), else the lowest real-time priority;
    None where the platform cannot set a thread's policy (not Linux)."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    lowest, highest = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        return min(os.sched_getparam(0).sched_priority + 1, highest)
    return lowest


def _core_sets(threads: int) -> list[set[int] | None]:
    """Per thread the cores it may run on: the process's cores dealt out in turn, so that no
    two threads wait for the same core (None for every thread where there are fewer cores
    than threads, or the platform cannot restrict a thread)."""
    cores = _allowed_cores()
    if threads < 2 or cores is None or len(cores) < threads:
        return [None] * threads
    return [set(cores[i::threads]) for i in range(threads)]


def _check_priority(priority) -> None:
    if priority is None:
        return
    low, high = ((os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO))
                 if hasattr(os, "SCHED_FIFO") else (1, 99))
    if not (isinstance(priority, int) and not isinstance(priority, bool) and low <= priority <= high):
        raise ValueError(f"priority must be an integer SCHED_FIFO priority in [{low}, {high}], "
                         f"got priority={priority!r}")


def _run_at(threads, priority: int | None) -> int | None:
    """Puts started `threads` under SCHED_FIFO at `priority`, all or none; returns the
    priority they got (None: none asked for, or refused, each thread then keeping the
    policy it inherited)."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return None
    ids = [thread.native_id for thread in threads]  # started threads have one
    inherited = [(os.sched_getscheduler(i), os.sched_getparam(i)) for i in ids]
    try:
        for i in ids:
            os.sched_setscheduler(i, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:  # not permitted here: every thread keeps the policy it inherited
        for i, (policy, param) in zip(ids, inherited, strict=True):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(i, policy, param)
        return None
    return priority


class ThreadPreparer:
    """Runs ``prepare(*args)`` (a policy's: k, x, u, memory) on the first free of `threads`
    threads; ``submit(*args)`` returns a future of (its result, seconds it ran).

    Args:
        prepare: The policy's ``prepare``.
        threads: How many threads wait for each request (default `default_threads`).
        backup_delay: The threads after the first leave a request to the first this long
            [s] before they may claim it (default 0: any thread at once). The first thread
            is then the one that prepares unless its core is held up, and the others do
            not compete with the simulation for their cores meanwhile.
        name: Prefix of the threads' names.
        priority: SCHED_FIFO priority of the threads (default None: the policy of the
            thread that makes them). Where the operating system refuses it, they keep
            that policy (see `priority`).

    Raises:
        ValueError: for a `threads` that is not a positive integer, a `backup_delay` that
            is not a finite number of seconds >= 0, or a `priority` outside SCHED_FIFO's
            range.
    """

    def __init__(self, prepare: typing.Callable, *, threads: int | None = None, backup_delay: float = 0.0,
                 name: str = "preparation", priority: int | None = None):
        threads = default_threads() if threads is None else threads
        if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
            raise ValueError(f"threads must be a positive integer, got threads={threads!r}")
        if not (isinstance(backup_delay, (int, float)) and not isinstance(backup_delay, bool)
                and math.isfinite(backup_delay) and backup_delay >= 0):
            raise ValueError("backup_delay must be a number of seconds >= 0, "
                             f"got backup_delay={backup_delay!r}")
        _check_priority(priority)
        self._prepare = prepare
        self._lock = threading.Lock()
        self._closed = False
        self._pending: _Job | None = None
        self._queues = [queue.SimpleQueue() for _ in range(threads)]
        cores = _core_sets(threads)
        self._threads = tuple(
            threading.Thread(target=self._serve, args=(requests, allowed, backup_delay if i else 0.0),
                             name=f"{name}-{i}", daemon=True)
            for i, (requests, allowed) in enumerate(zip(self._queues, cores, strict=True)))
        for thread in self._threads:
            thread.start()
        self._priority = _run_at(self._threads, priority)

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return self._threads

    @property
    def priority(self) -> int | None:
        """The SCHED_FIFO priority the threads run at, or None: they run under the policy of
        the thread that made them (none was asked for, or the operating system refused it)."""
        return self._priority

    def submit(self, *args) -> concurrent.futures.Future:
        """Offers ``prepare(*args)`` to every thread.

        Raises:
            RuntimeError: after `shutdown`.
        """
        job = _Job(concurrent.futures.Future(), args)
        with self._lock:
            if self._closed:
                raise RuntimeError("the preparation threads have been shut down")
            self._pending = job
        for requests in self._queues:
            requests.put(job)
        return job.future

    def _serve(self, requests: queue.SimpleQueue, cores: set[int] | None, delay: float) -> None:
        if cores:
            try:
                os.sched_setaffinity(0, cores)  # this thread's own
            except OSError:  # not allowed here: the scheduler places it
                pass
        while True:
            job = requests.get()
            if job is None:
                return
            if delay and job.claimed.wait(delay):  # the first thread has it
                continue
            if not job.claim.acquire(blocking=False):  # another thread has it
                continue
            job.claimed.set()
            if not job.future.set_running_or_notify_cancel():
                continue
            try:
                start = time.perf_counter()
                prepared = self._prepare(*job.args)
                result = (prepared, time.perf_counter() - start)
            except BaseException as error:  # handed to the waiting feedback
                job.future.set_exception(error)
            else:
                job.future.set_result(result)
            job = None  # the memory is not kept while waiting

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Ends the threads after the preparation they run (a request not started is
        cancelled when `cancel_futures`); waits for them when `wait`."""
        with self._lock:
            self._closed = True
            pending, self._pending = self._pending, None
        if cancel_futures and pending is not None:
            pending.future.cancel()  # only if no thread has started it
        for requests in self._queues:
            requests.put(None)
        if wait:
            for thread in self._threads:
                if thread is not threading.current_thread():
                    thread.join()


class DeclinedJobError(Exception):
    """A compiled job that declined (`CompiledIteration.run` status -1): its Python path
    has to run on a thread of the interpreter."""


class _CompiledFuture:
    """The outcome of one job of a `CompiledPreparer` (a future's `done`, `result`, `cancel`)."""

    def __init__(self, preparer: CompiledPreparer, sequence: int, job):
        self._preparer, self._sequence, self._job = preparer, sequence, job

    def done(self) -> bool:
        return int(self._preparer.finished[0]) >= self._sequence

    def cancel(self) -> bool:
        return False  # a job runs once it is posted

    def result(self, timeout: float | None = None):
        """(job, seconds) once its worker is done; concurrent.futures.TimeoutError when it
        is not within `timeout` seconds, `DeclinedJobError` when it declined."""
        finished = self._preparer.finished
        if int(finished[0]) < self._sequence:
            wait_ns = 3_600_000_000_000 if timeout is None else max(int(timeout * 1e9), 0)
            if wait_while_for(finished, np.int32(self._sequence - 1), wait_ns) < self._sequence:
                raise concurrent.futures.TimeoutError()
        if int(self._preparer.status[0]) < 0:
            raise DeclinedJobError()
        return self._job, self._job.seconds


class CompiledPreparer:
    """Runs compiled jobs (`cofc_drake.solvers.solver.CompiledIteration`, one at a time) on
    one thread that waits for them inside compiled code
    (`cofc_drake.kernels.loops.serve_iterations`): posting a job wakes it directly, and
    neither starting the job nor signalling its result needs the interpreter, which
    another thread may hold meanwhile (a `ThreadPreparer`'s threads need it to start).

    Args:
        loops: The plant's compiled loops (`CompiledLoops`) the jobs run on.
        priority: SCHED_FIFO priority of the thread, as for `ThreadPreparer`.
        name: The thread's name.
    """

    def __init__(self, loops, *, priority: int | None = None, name: str = "compiled-preparation"):
        _check_priority(priority)
        self._request = np.zeros(1, dtype=np.int32)
        self.finished = np.zeros(1, dtype=np.int32)
        """The sequence number of the last job done (int32)."""
        self.status = np.zeros(1, dtype=np.int64)
        """The last job's status (1 a descent, 0 none, -1 declined)."""
        self._addresses = np.zeros(27, dtype=np.int64)
        self._values = np.zeros(8)
        self._sizes = np.zeros(3, dtype=np.int64)
        self._held = [None]  # the job in flight with its arrays, alive until the next one
        self._sequence = 0
        self._closed = False
        cores = _core_sets(default_threads())[0]
        self._thread = threading.Thread(
            target=self._serve, args=(loops, cores, self._request, self._addresses, self._values, self._sizes,
                                      self.finished, self.status, self._held), name=name, daemon=True)
        self._thread.start()
        self._priority = _run_at((self._thread,), priority)

    @staticmethod
    def _serve(loops, cores, request, addresses, values, sizes, finished, status, held) -> None:
        del held  # only kept alive (by the thread's arguments): the job in flight and its arrays
        if cores:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, cores)
        seen = 0
        while True:
            try:
                loops.serve_iterations(request, addresses, values, sizes, finished, status, seen)
                return
            except Exception:  # raised in the compiled call (a LinAlgError on a non-finite value, say)
                seen = int(request[0])  # that job: reported declined, its Python path decides
                if seen < 0:  # shut down meanwhile: nothing left to report
                    return
                status[0] = -1
                post(finished, np.int32(seen))

    @property
    def priority(self) -> int | None:
        return self._priority

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return (self._thread,)

    def submit(self, job) -> _CompiledFuture:
        """Posts `job` (a `CompiledIteration`; the previous one must be done).

        Raises:
            RuntimeError: after `shutdown`.
        """
        if self._closed:
            raise RuntimeError("the compiled preparation thread has been shut down")
        arrays, values, sizes = job.served()
        self._held[0] = (job, arrays)
        self._addresses[:] = [array.ctypes.data for array in arrays]
        self._values[:] = values
        self._sizes[:] = sizes
        self._sequence += 1
        post(self._request, np.int32(self._sequence))
        return _CompiledFuture(self, self._sequence, job)

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Ends the thread after the job it runs; waits for it when `wait`."""
        del cancel_futures  # a posted job runs; nothing is queued
        if not self._closed:
            self._closed = True
            post(self._request, np.int32(-1))
        if wait and self._thread is not threading.current_thread():
            self._thread.join()
